# @package _global_
# More training rows than basis shapes (issue 15's strongest measured lever, not yet the default):
#   python train.py +experiment=more_rows
# The basis is fitted on 1000 random chairs (rank 1000, d ≤ 1000 as before); the other 8000
# non-held-out chairs are projected onto it (α = C V) and trained on (train_rows=all); the
# 1000 held-out chairs stay references and validation rows. Encoding 10 000 chairs at 64³ is
# about 0.2 s per chair and process at light load (~17 min with encoder.workers=2).
data:
  num_shapes: 10000
  select: random
  select_n: 1000
train_rows: all
