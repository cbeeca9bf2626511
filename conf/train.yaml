# python train.py d=512 loss.lambda=0.3   (schema: spodify.config.TrainConfig)
# Every default is the schema's (one place); this file picks the config groups. Print the composed
# config with `python train.py --cfg job`. The keys, by group:
#   d, train_rows (all | fit), alpha_normalization (minmax | standard | global), seed, batch_size,
#   ckpt_path ("last" or a file: resume), artifact_dir (an existing artifact instead of data + encoder),
#   data_on_device, checkpoint_every_n_steps, keep_checkpoints, compile, num_threads, paths.cache_dir
#   loss.*     lambda (L = (1 − λ) L_α + λ L_C), basis_mode (closed_form | materialize), P_mean, P_std
#   optim.*    the optimiser, built by _target_ (torch.optim.AdamW) as a partial: lr, weight_decay, betas, fused;
#              grad_clip (global norm, folded into fused AdamW) is the module's
#   scheduler.*  the learning-rate schedule, built by _target_ as a partial: warmup_steps, decay_steps
#              (linear decay to 0 over the last steps of trainer.max_steps); both 0: constant
#   ema.*      gamma (EDM2's power profile; null: exponential), decay, enabled, warmup, update_every
#   guide.*    autoguidance: enabled (train a weaker denoiser beside the main one), weight (the guidance
#              weight generation uses; 1: off), sigma_lo / sigma_hi (the σ range where it applies),
#              model (its network by _target_; model=mlp_small's), train_steps (train it for the first N steps only)
#   sampler.*  the EDM sampler of the training previews (spodify.config.SamplerConfig)
#   monitor.*  log_every_n_steps, preview_every_n_steps, num_preview_samples, preview_sampler_steps, sigma_bins, …
#   model=…    conf/model/ (the network F, built by _target_ with d); trainer=…  conf/trainer/ (lightning.Trainer's arguments)
#   experiment=…  conf/experiment/: a named study that sets several groups at once
defaults:
  - train_schema
  - data: chairs
  - encoder: default
  - model: mlp
  - trainer: default
  - _self_
  - experiment: null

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
