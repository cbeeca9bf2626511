# python generate.py run_dir=<training run> num_samples=16   (schema: spodify.config.GenerateConfig)
# Every default is the schema's (one place); `python generate.py --cfg job` prints them. The keys:
#   mode              sample | interpolate | reconstruct
#   baseline          gaussian | oracle: samples from a baseline of the training α, no model (spodify.baselines)
#   run_dir, ckpt     a training run directory (outputs/train/<time>) and its checkpoint (last, or a file)
#   artifact_dir      default: the artifact recorded in the checkpoint (its hash is checked)
#   out_dir           default: <run_dir>/samples (sample), <run_dir>/interpolations (interpolate)
#   num_samples, batch_size, seed, mesh_format, gallery_max, device (auto | cpu | cuda …)
#   d, inputs, max_shapes, n_points          mode=reconstruct: d features, meshes outside the data set,
#                                            shapes per split, surface samples for the Chamfer distance
#   interpolate_ids, interpolate_steps, interpolate_space (latent: PF-ODE inversion + slerp | alpha)
#   guidance          autoguidance weight (null: the run's guide.weight; 1: the main network alone)
#   guidance_interval [lo, hi]: the σ range where guidance applies (null: the run's guide.sigma_lo/hi)
#   sampler.*         num_steps, sigma_min, sigma_max, rho, S_churn, S_min, S_max, S_noise: the EDM Heun
#                     sampler (spodify.config.SamplerConfig), e.g. sampler.num_steps=32
defaults:
  - generate_schema
  - data: chairs          # used by mode=reconstruct only
  - encoder: default
  - _self_

hydra:
  run:
    dir: outputs/generate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
