"""Per-dimension affine normalisation of spectral features (DESIGN §2 "Normalising α").

Every kind is stored the same way, as α_min, α_max ∈ ℝ^d with

    α̂ = 6 (α − α_min) / (α_max − α_min) − 3,      α = (α̂ + 3) s + α_min,   s = (α_max − α_min) / 6

so checkpoints, denormalisation and the basis loss's scale s do not depend on the kind:

  minmax    α_min, α_max = the training rows' per-dimension minimum and maximum (the paper's):
            every dimension spans [-3, 3], the low-variance tail as much as the first ones
  standard  per-dimension z-score: s = std_i, centre = mean_i (also whitens)
  global    one scale for all dimensions, s = √(mean_i Var_i), centre = mean_i: α̂ keeps the
            spectrum's decay, so squared error in α̂ is squared error in DWT coefficients

A dimension with zero range (constant over the training rows) is given the range
[α − ½, α + ½], so it normalises to 0 and denormalises back to the constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from spodify.config import ALPHA_NORMALIZATIONS

Array = np.ndarray | Tensor




@dataclass
class AlphaNormalizer:
    """α_min, α_max: (d,) float64 arrays."""

    alpha_min: np.ndarray
    alpha_max: np.ndarray

    @classmethod
    def fit(cls, alpha: np.ndarray, eps: float = 1e-12, kind: str = "minmax") -> "AlphaNormalizer":
        """Statistics of training rows α: (n, d) for one of ALPHA_NORMALIZATIONS."""
        alpha = np.asarray(alpha, dtype=np.float64)
        if alpha.ndim != 2 or alpha.shape[0] < 1:
            raise ValueError(f"need training features of shape (n >= 1, d), got {alpha.shape}")
        if kind == "minmax":
            lo, hi = alpha.min(axis=0), alpha.max(axis=0)
        elif kind in ("standard", "global"):
            mean, std = alpha.mean(axis=0), alpha.std(axis=0)
            scale = std if kind == "standard" else np.full_like(std, np.sqrt(np.mean(std**2)))
            lo, hi = mean - 3 * scale, mean + 3 * scale
        else:
            raise ValueError(f"alpha_normalization must be one of {ALPHA_NORMALIZATIONS}, got {kind!r}")
        flat = (hi - lo) <= eps * max(1.0, float(np.abs(alpha).max()))
        lo = np.where(flat, lo - 0.5, lo)
        hi = np.where(flat, hi + 0.5, hi)
        return cls(alpha_min=lo, alpha_max=hi)

    @property
    def d(self) -> int:
        return int(self.alpha_min.shape[0])

    @property
    def scale(self) -> np.ndarray:
        """s = (α_max − α_min) / 6, the denormalisation scale: dα = s ⊙ dα̂. (d,)"""
        return (self.alpha_max - self.alpha_min) / 6

    def normalize(self, alpha: Array) -> Array:
        lo, hi = _like(self.alpha_min, alpha), _like(self.alpha_max, alpha)
        return 6 * (alpha - lo) / (hi - lo) - 3

    def denormalize(self, alpha_hat: Array) -> Array:
        lo, hi = _like(self.alpha_min, alpha_hat), _like(self.alpha_max, alpha_hat)
        return (alpha_hat + 3) * (hi - lo) / 6 + lo


def _like(stat: np.ndarray, x: Array) -> Array:
    if isinstance(x, Tensor):
        return torch.as_tensor(stat, dtype=x.dtype, device=x.device)
    return stat


__all__ = ["AlphaNormalizer"]
