# The learning-free encoder. The paper uses resolution 256; 64 keeps the demo minutes on a CPU.
resolution: 64
pad: 0.05
limiter: tanh        # tanh | clip | none
tanh_scale: 1.0      # k in g(f) = ½ tanh(k f) − ½ (paper: 1)
clip_value: 0.1      # NWD's truncation for limiter=clip
wavelet: coif1
wavelet_mode: symmetric
max_rank: 1000
workers: 2           # local processes; backend=dask without a scheduler: LocalCluster workers
backend: local       # local | dask (encoding and SVD as tasks on a dask.distributed cluster)
scheduler: null      # backend=dask: tcp://host:8786 or a scheduler file (.json); null: a LocalCluster
pictures: true       # basis.png, alpha_pca.png, alpha_tsne.png with every artifact
