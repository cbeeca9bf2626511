"""Baseline generators of spectral features, scored beside every trained run.

  oracle    training shapes' own α decoded through the basis: what the representation can
            show at best (1-NNA near 50 %); a generator cannot beat it on these metrics
  gaussian  a full-covariance Gaussian fitted to the training α (the classic PCA shape
            model): a diffusion model that does no better has learnt only mean and covariance

Both return α (n, d) in the artifact's units (not normalised), ready for
`spodify.encoder.decode.decode_features`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spodify.config import BASELINES


@dataclass
class GaussianAlpha:
    """N(mean, L Lᵀ) over α: mean (d,), factor L (d, d) from the eigendecomposition of the
    sample covariance (negative round-off eigenvalues clipped to 0)."""

    mean: np.ndarray
    factor: np.ndarray

    @classmethod
    def fit(cls, alpha: np.ndarray) -> "GaussianAlpha":
        """Fit to training rows α: (n ≥ 2, d)."""
        alpha = np.asarray(alpha, dtype=np.float64)
        if alpha.ndim != 2 or alpha.shape[0] < 2:
            raise ValueError(f"a Gaussian needs at least 2 training rows of shape (n, d), got {alpha.shape}")
        mean = alpha.mean(axis=0)
        cov = np.cov(alpha, rowvar=False).reshape(alpha.shape[1], alpha.shape[1])
        w, U = np.linalg.eigh(cov)
        return cls(mean=mean, factor=U * np.sqrt(np.clip(w, 0.0, None)))

    @property
    def covariance(self) -> np.ndarray:
        return self.factor @ self.factor.T

    def sample(self, n: int, seed: int = 0) -> np.ndarray:
        """n draws, (n, d) float64; deterministic per seed."""
        z = np.random.default_rng(seed).standard_normal((int(n), self.mean.shape[0]))
        return self.mean + z @ self.factor.T


def oracle_alpha(alpha: np.ndarray, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n training rows (without replacement while n ≤ rows), and their row indices."""
    alpha = np.asarray(alpha)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(alpha), size=int(n), replace=int(n) > len(alpha))
    return alpha[idx], idx


def baseline_alpha(kind: str, train_alpha: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """α (n, d) from the named baseline ('oracle' or 'gaussian') of the training rows."""
    if kind == "oracle":
        return oracle_alpha(train_alpha, n, seed)[0]
    if kind == "gaussian":
        return GaussianAlpha.fit(train_alpha).sample(n, seed)
    raise ValueError(f"unknown baseline {kind!r}; choose one of {BASELINES}")


__all__ = ["BASELINES", "GaussianAlpha", "baseline_alpha", "oracle_alpha"]
