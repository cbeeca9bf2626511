# @package _global_
# A CPU-sized schedule (sizes measured in docs/results.md), combined with an ablation:
#   python train.py -m '+experiment=[ablation_d,cpu_schedule]' hydra.sweep.dir=outputs/results/ablation_d
# Same data and encoder as the ablation it is combined with (so artifacts are shared), fewer steps,
# one torch thread and one encoding process (the machine is shared), no preview renders.
num_threads: 1
encoder:
  workers: 1
trainer:
  max_steps: 6000
  val_check_interval: 2000
  enable_progress_bar: false
checkpoint_every_n_steps: 6000
monitor:
  preview_every_n_steps: 0
