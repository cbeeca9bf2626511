"""The SpoDify loss: L = (1 − λ) L_α + λ L_C  (paper eq. 5–7, DESIGN §2 "Loss").

With y = α̂ (normalised features), e = D(y + n; σ) − y, n ~ N(0, σ² I),
ln σ ~ N(P_mean, P_std²), w = λ(σ) = (σ² + σ_d²)/(σ σ_d)² and s = (α_max − α_min)/6:

    L_α = w · ‖e‖² / d                                            mean over the d features
    L_C = w · ‖(denorm(D) − denorm(y)) V_dᵀ‖² / ‖s‖²              "materialize"
        = w · ‖s ⊙ e‖² / ‖s‖²                                     "closed_form"

Convention (docs/results.md, "The loss scale"): both terms are weighted means of the same
per-feature squared error e_i², L_α with uniform weights 1/d, L_C with the basis-energy
weights s_i²/‖s‖² (the DWT-coefficient error the paper's L_C measures, divided by ‖s‖² instead
of m). For e of equal size in every feature L_C = L_α, so λ interpolates between uniform and
basis-energy weighting. The paper gives no constant; with L_C a plain mean over m it would be
d·mean(s²)/m ≈ 0.002–0.04 of L_α on our artifacts and λ ∈ (0, 1) would barely move the model.

The two forms of L_C are equal because V_d has orthonormal columns (‖e V_dᵀ‖ = ‖e‖)
and denorm(a) − denorm(b) = s ⊙ (a − b). The closed form never touches the basis
(m × d, gigabytes at 256³).

Every function returns per-sample terms of shape (B,), so callers can bin by σ.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
from torch import Tensor

from spodify.config import LossConfig
from spodify.diffusion.edm import loss_weight, sample_training_sigma
from spodify.diffusion.normalize import AlphaNormalizer

BASIS_MODES = ("closed_form", "materialize")


def loss_alpha(D: Tensor, y: Tensor, weight: Tensor) -> Tensor:
    """L_α per sample: w · mean_d (D − y)². D, y: (B, d); weight: (B, 1) → (B,)."""
    return weight.flatten() * (D - y).square().mean(dim=1)


def loss_basis_closed_form(D: Tensor, y: Tensor, weight: Tensor, s: Tensor) -> Tensor:
    """L_C per sample by the shortcut: w · ‖s ⊙ (D − y)‖² / ‖s‖². s: (d,) → (B,)."""
    return weight.flatten() * (s * (D - y)).square().sum(dim=1) / s.square().sum()


def loss_basis_materialized(
    D: Tensor, y: Tensor, weight: Tensor, alpha_min: Tensor, s: Tensor, V: Tensor
) -> Tensor:
    """L_C per sample for real: w · ‖(denorm(D) − denorm(y)) V_dᵀ‖² / ‖s‖². V: (m, d) → (B,)."""

    def denorm(a: Tensor) -> Tensor:
        return (a + 3) * s + alpha_min

    C_err = (denorm(D) - denorm(y)) @ V.T  # (B, m): error in DWT coefficients
    return weight.flatten() * C_err.square().sum(dim=1) / s.square().sum()


@dataclass
class LossTerms:
    """Per-sample terms, each (B,): σ, L_α, L_C and L = (1 − λ) L_α + λ L_C."""

    sigma: Tensor
    loss_alpha: Tensor
    loss_basis: Tensor
    loss: Tensor


class SpoDifyLoss:
    """EDM training loss with the basis term. Call as `loss(D, y)` with D an EDMPrecond.

    lam: λ; alpha_min, s: (d,) denormalisation (offset, scale); basis_mode "closed_form"
    (V not needed) or "materialize" (V: (m, d) given to `__call__`).
    """

    def __init__(
        self,
        lam: float,
        alpha_min: Tensor,
        s: Tensor,
        P_mean: float = LossConfig.P_mean,
        P_std: float = LossConfig.P_std,
        basis_mode: str = LossConfig.basis_mode,
    ) -> None:
        if basis_mode not in BASIS_MODES:
            raise ValueError(f"loss.basis_mode must be one of {BASIS_MODES}, got {basis_mode!r}")
        if not 0.0 <= lam <= 1.0:
            raise ValueError(f"loss.lambda must be in [0, 1], got {lam}")
        self.lam, self.P_mean, self.P_std, self.basis_mode = float(lam), P_mean, P_std, basis_mode
        self.alpha_min, self.s = alpha_min, s

    def __call__(
        self,
        D: torch.nn.Module,
        y: Tensor,
        V: Optional[Tensor] = None,
        generator: Optional[torch.Generator] = None,
        class_labels: Optional[Tensor] = None,
    ) -> LossTerms:
        """y: (B, d) normalised clean features (class_labels (B,): their categories, for a
        class-conditional D) → per-sample LossTerms."""
        sigma = sample_training_sigma(y.shape[0], self.P_mean, self.P_std, device=y.device, generator=generator)
        weight = loss_weight(sigma, D.sigma_data)
        n = torch.randn(y.shape, device=y.device, dtype=y.dtype, generator=generator) * sigma
        D_yn = D(y + n, sigma) if class_labels is None else D(y + n, sigma, class_labels)
        L_alpha = loss_alpha(D_yn, y, weight)
        if self.basis_mode == "closed_form":
            L_C = loss_basis_closed_form(D_yn, y, weight, self.s)
        else:
            if V is None:
                raise ValueError("basis_mode='materialize' needs the basis V_d (m, d)")
            L_C = loss_basis_materialized(D_yn, y, weight, self.alpha_min, self.s, V)
        L = (1 - self.lam) * L_alpha + self.lam * L_C
        return LossTerms(sigma=sigma.flatten(), loss_alpha=L_alpha, loss_basis=L_C, loss=L)


def check_basis_shortcut(
    alpha: np.ndarray,
    V: np.ndarray,
    batch_size: int = 64,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
    block_rows: int = 1 << 16,
) -> tuple[float, float]:
    """Both forms of L_C on real features: (closed form, materialised), batch means.

    alpha: (n, d) raw spectral features (normalised here with their own min–max);
    V: (m, d) basis, e.g. `artifact.basis(d)` (a memmap is fine: it is read in row
    blocks, so a 130³ basis needs no extra memory). D is α̂ plus EDM training noise
    of random level, i.e. what the denoiser outputs early in training.
    """
    g = torch.Generator().manual_seed(seed)
    norm = AlphaNormalizer.fit(alpha)
    rows = torch.randint(0, alpha.shape[0], (batch_size,), generator=g)
    y = torch.as_tensor(norm.normalize(np.asarray(alpha, dtype=np.float64)), dtype=dtype)[rows]
    sigma = sample_training_sigma(batch_size, generator=g).to(dtype)
    D = y + torch.randn(y.shape, generator=g, dtype=dtype) * sigma
    weight = loss_weight(sigma, y.std())
    s = torch.as_tensor(norm.scale, dtype=dtype)
    alpha_min = torch.as_tensor(norm.alpha_min, dtype=dtype)
    closed = loss_basis_closed_form(D, y, weight, s).mean().item()
    sq = torch.zeros(batch_size, dtype=dtype)
    for a in range(0, V.shape[0], block_rows):  # the squared norm over m is a sum over row blocks
        Vb = torch.as_tensor(np.array(V[a : a + block_rows]), dtype=dtype)
        sq += loss_basis_materialized(D, y, weight, alpha_min, s, Vb)
    return closed, sq.mean().item()


__all__ = [
    "BASIS_MODES",
    "check_basis_shortcut",
    "loss_alpha",
    "loss_basis_closed_form",
    "loss_basis_materialized",
    "LossTerms",
    "SpoDifyLoss",
]
