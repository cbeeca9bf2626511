# Embedded: procedural tables (four legs with or without an apron, pedestal on a disc or a star,
# trestle; rectangular or round tops). The family with thin parts: tops 3–6 cm thick on a 0.7–1.6 m
# top, legs 3.5–6.5 cm, about 1–3 voxels at 64³. As data=chairs: 10 000 shapes, 1000 validation and
# 1000 test references, the basis fitted on 1000 random ones of the other 8000.
name: tables
source: procedural
family: tables
num_shapes: 10000
select: random
select_n: null   # min(1000, every training candidate): follows data.num_shapes (DataConfig)
