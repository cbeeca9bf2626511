# python generate.py run_dir=<training run> num_samples=16   (schema: spodify.config.GenerateConfig)
defaults:
  - generate_schema
  - data: chairs          # used by mode=reconstruct only
  - encoder: default
  - _self_

mode: sample              # sample | interpolate | reconstruct
baseline: null            # gaussian | oracle: samples from a baseline of the training α, no model (spodify.baselines)
run_dir: null             # a training run directory (outputs/train/<time>)
ckpt: last                # <run_dir>/checkpoints/last.ckpt, or a checkpoint file
artifact_dir: null        # default: the artifact recorded in the checkpoint (its hash is checked)
out_dir: null             # default: <run_dir>/samples (sample), <run_dir>/interpolations (interpolate)
num_samples: 16
batch_size: 64
seed: 0
mesh_format: obj
gallery_max: 16
device: auto
max_shapes: null          # mode=reconstruct: at most this many shapes per split
n_points: 100000          # mode=reconstruct: surface samples per mesh for the Chamfer distance
interpolate_ids: []       # two shape ids or indices into the artifact's fit shapes; default [0, 1]
interpolate_steps: 8
interpolate_space: latent # latent (PF-ODE inversion + slerp) | alpha (linear in α)

# sampler.num_steps, sigma_min, sigma_max, rho, S_churn, S_min, S_max, S_noise: the EDM Heun
# sampler's settings; their defaults are spodify.config.SamplerConfig's (one place), e.g. sampler.num_steps=32

hydra:
  run:
    dir: outputs/generate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
