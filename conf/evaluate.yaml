# python evaluate.py run_dir=<training run>   (schema: spodify.config.EvaluateConfig)
# Every default is the schema's (one place); `python evaluate.py --cfg job` prints them. The keys:
#   run_dir           a training run: samples (reused when made the same way, else drawn) vs one reference split
#   split             test (the tables) | validation (choosing settings): the artifact's reference split
#   samples, references, train   or: folders of generated, reference and (for novelty) training meshes
#   sweep_dir         or: a Hydra multirun directory → one row per run
#   num_samples       null: as many as references (the protocol); max_references: a cap on them
#   novelty_train     training rows for novelty (null: every one, fit and projected, the protocol; N: the first N; 0: none)
#   baselines         also score the oracle and a Gaussian on α beside run_dir (spodify.baselines)
#   guidance          with run_dir: the autoguidance weight to sample with (null: the run's; 1: off)
#   guidance_interval with run_dir: [lo, hi], the σ range where guidance applies (null: the run's)
#   chamfer_threads   CPU threads of the Chamfer engine (null: all CPUs of this process)
#   workers           processes loading and sampling source meshes for the clouds (null: all CPUs; cached by content)
#   mesh_format       the format of the samples evaluate draws (ply: binary, 15x faster to write and read than obj)
#   emd, emd_method (auction | exact | sinkhorn), emd_eps   also MMD / COV / 1-NNA with EMD (slow)
#   n_points, normalization (unit_cube, the paper's | unit_sphere, PointFlow's), seed, device, regenerate
defaults:
  - evaluate_schema
  - _self_

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    chdir: false
