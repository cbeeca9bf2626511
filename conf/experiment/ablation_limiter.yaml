# @package _global_
# The paper's Table 3 "w/o g, L_C" row: no limiter and no basis loss.
#   python train.py -m experiment=ablation_limiter   (a new artifact: the limiter changes the rows)
# Both values are sweep parameters (one value each) so they appear as columns in
# `python evaluate.py sweep_dir=...`, next to the rows of experiment=ablation_loss.
encoder:
  limiter: none
loss:
  lambda: 0.0
hydra:
  sweeper:
    params:
      encoder.limiter: none
      loss.lambda: 0
