"""SpoDify: spectral-domain diffusion for 3D shape generation.

The folders are the stages of the data flow; each layer imports only the layers below it
(docs/architecture.md, checked by tests/test_architecture.py):

  io, config   atomic file writes and JSON; every schema and default
  data/        mesh sources (procedural families, folders, ShapeNet, ModelNet) and loading
  encoder/     learning-free, numpy: normalise, SDF, limiter, wavelet, store, SVD basis, artifact, decode
  metrics/     Chamfer, MMD, COV, 1-NNA, JSD, novelty, mesh quality
  selection    representative selection (Chamfer matrix, diffusion maps, k-means) as a record
  diffusion/   pure torch: EDM, sampler, loss, denoiser, normaliser, Generator (a trained sampler)
  viz/         headless pictures (render, artifact pictures, diagnostics)
  pipeline/    orchestration behind train.py / generate.py / evaluate.py: prepare, Dask, generate, evaluate
  training/    Lightning adapters: DataModule, LightningModule, callbacks, train(cfg)
"""

__version__ = "0.1.0"
