# python evaluate.py run_dir=<training run>   (schema: spodify.pipeline.evaluate.EvaluateConfig)
defaults:
  - evaluate_schema
  - _self_

run_dir: null          # a training run: samples (reused or generated) vs its held-out shapes
samples: null          # or: a folder of generated meshes ...
references: null       # ... and a folder of reference meshes
train: null            # optional folder of training meshes (shape novelty)
sweep_dir: null        # or: a Hydra multirun directory → one row per run
num_samples: null      # null: as many as references (the protocol)
max_references: null
novelty_train: null     # training shapes for novelty (null: all, the paper's protocol; N: the first N; 0: none)
baselines: true          # also score the oracle and a Gaussian on α beside run_dir (spodify.baselines)
chamfer_threads: null   # CPU threads of the Chamfer engine (null: all CPUs of this process)
n_points: 2048
normalization: unit_cube   # the paper's; unit_sphere as in PointFlow
seed: 0
emd: false               # also MMD / COV / 1-NNA with EMD (slow: docs/performance.md)
emd_method: auction      # auction (<= emd_eps above the exact EMD) | exact (scipy assignment) | sinkhorn (biased, comparison only)
emd_eps: 1.0e-4          # the auction's final epsilon, length units (> 0)
device: auto
regenerate: false

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    chdir: false
