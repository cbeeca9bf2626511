# @package _global_
# A CPU-sized schedule for the ablation tables (docs/results.md), combined with an ablation:
#   python train.py -m 'experiment=[ablation_d,cpu_schedule]' hydra.sweep.dir=outputs/results/ablation_d
# Same data and encoder as the ablation it is combined with (artifacts are shared), the small
# denoiser, 12k instead of 100k steps, one torch thread and one encoding process (the machine
# is shared), no preview renders; why mlp_small at this budget: docs/results.md.
# No guide (the small denoiser is the default guide's size, and a guide must be weaker), batch 32
# and the exponential EMA at decay 0.999: the settings docs/results.md's tables were measured with.
defaults:
  - override /model: mlp_small
guide:
  enabled: false
batch_size: 32
ema:
  gamma: null
num_threads: 1
encoder:
  workers: 1
trainer:
  max_steps: 12000
  val_check_interval: 4000
  enable_progress_bar: false
checkpoint_every_n_steps: 12000
monitor:
  preview_every_n_steps: 0
