"""Spectral-domain diffusion, pure torch (no Lightning, no Hydra):

  edm        EDM preconditioning c_skip/c_out/c_in/c_noise, λ(σ), training noise levels
  sampling   schedules (`sigmas`) and solvers (`sample_heun`, `invert_heun`) with k-diffusion's API
  denoiser   the residual MLP F(c_in x, c_noise) on d-dimensional α̂
  loss       L = (1 − λ) L_α + λ L_C, with L_C in closed form or materialised through V_d
  normalize  per-dimension normalisation of α to [-3, 3]
  generator  a trained sampler (EMA network, normaliser, σ_data) loaded from a checkpoint
"""

from spodify.diffusion.denoiser import MLPDenoiser, count_parameters
from spodify.diffusion.edm import EDMPrecond
from spodify.diffusion.generator import Generator
from spodify.diffusion.loss import LossTerms, SpoDifyLoss
from spodify.diffusion.normalize import AlphaNormalizer
from spodify.diffusion.sampling import get_sigmas_karras, invert, sample, sample_heun, sigmas

__all__ = [
    "MLPDenoiser",
    "count_parameters",
    "EDMPrecond",
    "Generator",
    "get_sigmas_karras",
    "sigmas",
    "sample",
    "sample_heun",
    "invert",
    "SpoDifyLoss",
    "LossTerms",
    "AlphaNormalizer",
]
