# @package _global_
# The paper's setting: 256³ SDF, 130³ low-pass coefficients, its limiter as written (eq. 2, k = 1),
# a basis of at most n = 1000 fit rows (the paper's n; the embedded chairs: 1000 fit + 7000
# projected training rows). python train.py encoder=paper   (docs/results.md, "The paper's setting")
defaults:
  - /encoder/default@encoder
  - _self_
encoder:
  resolution: 256
  tanh_scale: 1.0
data:
  select_n_max: 1000
