# @package _global_
# A CPU-sized schedule for the ablation tables (docs/results.md), combined with an ablation:
#   python train.py -m 'experiment=[ablation_d,cpu_schedule]' hydra.sweep.dir=outputs/results/ablation_d
# Same data and encoder as the ablation it is combined with (artifacts are shared), the small
# denoiser, 12k instead of 100k steps, one torch thread and one encoding process (the machine
# is shared), no preview renders. Measured on our 2-core VM at light load, d = 512, one thread:
# mlp_small 157-170 it/s, the default mlp (4.07M parameters) 36.6 it/s; at equal wall time
# (7000 vs 1500 steps, ~45 s) mlp_small reached a lower validation loss (0.747 vs 0.759).
# No guide: the small denoiser is the default guide's size (a guide must be weaker), and the
# ablation tables were measured without autoguidance — and at batch 32 with EMA decay 0.999
# (the defaults before session 7), kept here so the preset reproduces those tables.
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
