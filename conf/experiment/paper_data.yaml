# @package _global_
# The paper's data protocol: n = 1000 shapes, the basis fitted on the 900 not held out, the
# denoiser trained on those 900 rows only. python train.py experiment=paper_data
# (The default trains on 9000 rows projected onto a basis of 1000: docs/generator.md measures why.)
data:
  num_shapes: 1000
  select: all
  select_n: null
train_rows: fit
