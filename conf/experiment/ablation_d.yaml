# @package _global_
# The paper's Table 2 (representation dimension): python train.py -m experiment=ablation_d
# One artifact serves all four runs (same data + encoder → same cache key, truncated at load).
# d ≤ n: the paper fits its basis on n = 1000 shapes, so d = 1000 needs 1000 fit shapes.
# With data.heldout_fraction = 0.1, 1111 shapes leave 1000 to fit (111 held out for evaluation);
# the default 1000 shapes would give rank 900 and d = 1000 would stop with a message.
data:
  num_shapes: 1111
hydra:
  sweeper:
    params:
      d: 256,512,786,1000
