"""Lightning adapters around spodify.diffusion (synthetic artifacts for tests: spodify.testing):

  datamodule  SpectralDataModule: artifact → α̂ on the device, batches by index
  module      SpoDifyModule: EDM + MLP denoiser, λ-weighted basis loss, EMA, checkpoint facts
  callbacks   PreviewCallback: EMA samples → meshes → TensorBoard image/mesh/Chamfer
  run         train(cfg): what train.py runs (Trainer, logger, last.ckpt, run.json)
"""

from spodify.training.datamodule import DeviceBatches, SpectralDataModule
from spodify.training.module import SpoDifyModule, check_artifact_hash

__all__ = ["DeviceBatches", "SpectralDataModule", "SpoDifyModule", "check_artifact_hash"]
