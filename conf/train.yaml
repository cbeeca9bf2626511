# python train.py d=512 loss.lambda=0.3   (schema: spodify.config.TrainConfig)
defaults:
  - train_schema
  - data: chairs
  - encoder: default
  - model: mlp
  - _self_

d: 512
train_rows: all         # all: every shape not held out, projected onto the basis (data.select=random) | fit: the basis's fit shapes only
alpha_normalization: minmax  # minmax (paper) | standard | global (one scale for every feature)
seed: 0
batch_size: 32
ckpt_path: null          # "last" = <run dir>/checkpoints/last.ckpt (with hydra.run.dir=<run>), or a file
artifact_dir: null       # use an existing spectral artifact instead of data + encoder
data_on_device: true     # α̂ lives on the device, batches by index (false: torch DataLoader)
checkpoint_every_n_steps: 5000

loss:
  lambda: 0.3            # L = (1 − λ) L_α + λ L_C
  basis_mode: closed_form  # closed_form (exact shortcut, no basis in memory) | materialize
  P_mean: -1.2
  P_std: 1.2

optim:
  lr: 5.0e-4
  weight_decay: 0.0
  betas: [0.9, 0.999]
  warmup_steps: 0
  decay_steps: 0         # linear decay to 0 over the last decay_steps of trainer.max_steps (warmup-stable-decay)
  grad_clip: 1.0         # global norm; folded into fused AdamW
  fused: true

ema:
  decay: 0.999
  warmup: true
  update_every: 1

sampler:                 # used for the training previews
  num_steps: 64
  sigma_min: 0.002
  sigma_max: 80.0
  rho: 5.0

monitor:
  log_every_n_steps: 50
  preview_every_n_steps: 2000
  num_preview_samples: 8
  preview_sampler_steps: 32
  sigma_bins: 6

trainer:                 # keyword arguments of lightning.Trainer (others: +trainer.<key>=<value>)
  accelerator: auto
  devices: 1
  strategy: auto
  num_nodes: 1
  precision: 32-true
  max_steps: 40000       # the paper: 100k; 40k trains the default in 28-45 min on our 2-core CPU (docs/results.md: 43.6 min at one thread measured, 28 min at two extrapolated)
  max_epochs: -1
  max_time: null
  val_check_interval: 2000   # in optimiser steps (check_val_every_n_epoch is null)
  check_val_every_n_epoch: null
  limit_val_batches: null
  num_sanity_val_steps: 0
  accumulate_grad_batches: 1
  gradient_clip_val: null    # null: optim.grad_clip (folded into fused AdamW)
  enable_progress_bar: true
  enable_checkpointing: true
  deterministic: false
  fast_dev_run: false
  profiler: null

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [ckpt_path, artifact_dir, num_threads, paths.cache_dir, trainer.enable_progress_bar, experiment]
