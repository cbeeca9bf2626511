# @package _global_
# One model for chairs, airplanes and tables (issue 28), the recipe measured in docs/results.md
# ("One model, several categories"): python train.py experiment=multi_category
# The embedded families (3000 of each, one shared basis), batch 256 at lr 2e-3 decayed over the last
# third (the make-demo recipe), 6000 steps (~8 min on two cores), and autoguidance at w = 2: chosen on
# the validation shapes, where w = 4 (the single-category choice) over-guides the class-conditional
# model (1-NNA 77 / 82 / 85.5 against 68.5 / 81.5 / 72.9 at w = 2) and classifier-free guidance
# helps no category (generate.py guidance_mode=cfg still offers it).
# Measured at 64³ with k = 1 (the default then), so pinned there; at the 128³ default untried.
defaults:
  - override /data: multi
encoder:
  resolution: 64
  tanh_scale: 1.0
batch_size: 256
optim:
  lr: 2.0e-3
scheduler:
  decay_steps: 2000
trainer:
  max_steps: 6000
guide:
  weight: 2.0
  train_steps: null  # the guide trains the whole run, as measured
ema:
  gamma: 2.0  # as measured (the single-category 128³ default's 0 was chosen on 40 000 steps)
