# python evaluate.py run_dir=<training run>   (schema: spodify.pipeline.evaluate.EvaluateConfig)
# Every default is the schema's (one place); `python evaluate.py --cfg job` prints them. The keys:
#   run_dir           a training run: samples (reused or generated) vs its held-out shapes
#   samples, references, train   or: folders of generated, reference and (for novelty) training meshes
#   sweep_dir         or: a Hydra multirun directory → one row per run
#   num_samples       null: as many as references (the protocol); max_references: a cap on them
#   novelty_train     training shapes for novelty (null: all, the paper's protocol; N: the first N; 0: none)
#   baselines         also score the oracle and a Gaussian on α beside run_dir (spodify.baselines)
#   chamfer_threads   CPU threads of the Chamfer engine (null: all CPUs of this process)
#   n_points, normalization (unit_cube, the paper's | unit_sphere, PointFlow's), seed, device, regenerate
#   emd               also MMD / COV / 1-NNA with the earth mover's distance (slow: docs/performance.md)
#   emd_method        auction (at most emd_eps above the exact EMD) | exact (scipy's assignment) | sinkhorn (biased)
#   emd_eps           the auction's final epsilon, length units (> 0)
defaults:
  - evaluate_schema
  - _self_

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    chdir: false
