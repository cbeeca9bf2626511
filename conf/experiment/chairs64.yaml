# @package _global_
# The default before session 14 (issue 24): 64³ fields (34³ low-pass coefficients), the paper's
# limiter k = 1, the basis fitted on 1000 of the 8000 training chairs, d = 512. Its numbers:
# docs/results.md ("The default at 64³"); at 64³ the oracle's chairs are one piece in ~58 %.
# python train.py experiment=chairs64     (~9 min encoding, 22 min training on 2 cores)
encoder:
  resolution: 64
  tanh_scale: 1.0
data:
  select_n_max: 1000
d: 512
