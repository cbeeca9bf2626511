# The learning-free encoder at spodify.config.EncoderConfig's values (one place): resolution 128
# (66³ low-pass coefficients; the paper: 256, encoder=paper; 64³ breaks thin parts even in the
# oracle, docs/encoder.md), pad 0.05, limiter tanh with tanh_scale 8 (k in g(f) = ½ tanh(k f) − ½;
# at 128³ k = 8 keeps more chairs whole than the paper's k = 1, which is nearly affine over the cube;
# clip_value 0.1 for NWD's limiter=clip), wavelet coif1 (symmetric), max_rank 1000, workers 2 local
# processes, backend local (dask: encoding and SVD as tasks on a dask.distributed cluster;
# scheduler: tcp://host:8786, a scheduler file or null for a LocalCluster), pictures true
# (basis.png, alpha_pca.png, alpha_tsne.png with every artifact), store_projected alpha (the store
# keeps full rows of the fit shapes only, α = C V of the others; full: every shape's row,
# docs/encoder.md "Storage"). The previous default (64³, k = 1, n = 1000): experiment=chairs64.
