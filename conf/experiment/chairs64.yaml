# @package _global_
# The default before session 14 (issue 24): 64³ fields (34³ low-pass coefficients), the paper's
# limiter k = 1, the basis fitted on 1000 of the 8000 training chairs, d = 512. Its numbers:
# docs/results.md ("The 64³ default on the test split", session 8: 1-NNA 65.0 %, 64.4 % of the samples
# and 54.8 % of the oracle in one piece). python train.py experiment=chairs64   (encoding 10 000
# chairs: 21 min measured beside other jobs, ~6 min projected quiet; training 25.5–30.3 min on 2 cores)
encoder:
  resolution: 64
  tanh_scale: 1.0
data:
  select_n_max: 1000
d: 512
guide:
  train_steps: null  # the guide trained the whole run in every 64³ measurement
ema:
  gamma: 2.0  # session 7's choice at 64³ (the 128³ default is 0 since session 20)
