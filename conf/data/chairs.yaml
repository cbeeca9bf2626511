# Embedded default: procedural chairs (4 legs / pedestal / sled, arms, slatted or solid backs).
# 10 000 chairs in four named splits (DataConfig: validation_fraction = test_fraction = 0.1):
# 1000 validation references (choosing settings, training previews), 1000 test references (the
# reported tables), the basis fitted on 4000 random ones of the other 8000 (select_n_max; the
# paper's n is 1000: encoder=paper, experiment=chairs64), and the remaining 4000 projected onto it
# (α = C V); the model trains on all 8000
# (TrainConfig: train_rows=all). On 900 rows the denoiser does no better than a Gaussian fitted to α
# (docs/generator.md); the paper's own setting is experiment=paper_data (1000 chairs, fit rows only).
# Encoding 10 000 chairs at 128³ (the default encoder): 18 min 17 s on two processes from an empty
# store (once; cached there), docs/performance.md.
name: chairs
source: procedural
family: chairs
num_shapes: 10000
select: random
select_n: null       # min(select_n_max, every training candidate): follows data.num_shapes (DataConfig)
select_n_max: 4000   # 4000 fit rows (the rest projected): the 128³ oracle keeps 84 % of 200 validation chairs whole at d = 512, 1000 fit rows 76 % (docs/encoder.md)
