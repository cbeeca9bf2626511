# @package _global_
# The measured successor of the 64³ default (session 13, issue 24; docs/results.md "128³, n = 4000"):
# 128³ fields (66³ low-pass coefficients), limiter k = 8, the basis fitted on 4000 of the 8000
# training chairs (the oracle's one-piece share grows with n: docs/encoder.md "More fit rows"), d = 512.
# python train.py experiment=chairs128     (~14 min encoding with a partly warm store, 22 min training on 2 cores)
encoder:
  resolution: 128
  tanh_scale: 8.0
data:
  select_n: 4000
d: 512
