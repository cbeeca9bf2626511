# @package _global_
# The paper's data protocol: n = 1000 shapes, the basis fitted on the 800 that are neither
# validation nor test references (100 each), the denoiser trained on those 800 rows only.
# python train.py experiment=paper_data
# (The default trains on 8000 rows, 7000 of them projected onto a basis of 1000: docs/generator.md.)
data:
  num_shapes: 1000
  select: all
  select_n: null
train_rows: fit
