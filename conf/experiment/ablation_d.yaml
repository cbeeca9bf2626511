# @package _global_
# The paper's Table 2 (representation dimension): python train.py -m experiment=ablation_d
# One artifact serves all four runs (same data + encoder → same cache key, truncated at load).
# d ≤ n: the paper fits its basis on n = 1000 shapes, so d = 1000 needs 1000 fit shapes.
# With data.validation_fraction = data.test_fraction = 0.1, 1250 shapes leave 1000 to fit (125
# validation and 125 test references); 1000 shapes would give rank 800 and d = 1000 would stop
# with a message before any encoding.
data:
  num_shapes: 1250
hydra:
  sweeper:
    params:
      d: 256,512,786,1000
