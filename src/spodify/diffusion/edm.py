"""EDM (Karras et al. 2022): preconditioning and training noise levels.

Preconditioning (EDM Table 1, column "ours"), with σ_d = σ_data measured on α̂:

    c_skip(σ)  = σ_d² / (σ² + σ_d²)
    c_out(σ)   = σ σ_d / √(σ² + σ_d²)
    c_in(σ)    = 1 / √(σ² + σ_d²)
    c_noise(σ) = ¼ ln σ
    D(x; σ)    = c_skip(σ) x + c_out(σ) F(c_in(σ) x, c_noise(σ))

Training: ln σ ~ N(P_mean, P_std²), loss weight λ(σ) = (σ² + σ_d²) / (σ σ_d)².

Sampling (the probability-flow ODE over Karras time steps, Heun's method): `spodify.diffusion.sampling`.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from spodify.config import LossConfig  # the defaults, defined once

# ----------------------------------------------------------------------------- preconditioning


def c_skip(sigma: Tensor, sigma_data: float | Tensor) -> Tensor:
    return sigma_data**2 / (sigma**2 + sigma_data**2)


def c_out(sigma: Tensor, sigma_data: float | Tensor) -> Tensor:
    return sigma * sigma_data / (sigma**2 + sigma_data**2).sqrt()


def c_in(sigma: Tensor, sigma_data: float | Tensor) -> Tensor:
    return 1 / (sigma**2 + sigma_data**2).sqrt()


def c_noise(sigma: Tensor) -> Tensor:
    return sigma.log() / 4


def loss_weight(sigma: Tensor, sigma_data: float | Tensor) -> Tensor:
    """λ(σ) = (σ² + σ_d²) / (σ σ_d)²: makes the effective training target F's unit variance."""
    return (sigma**2 + sigma_data**2) / (sigma * sigma_data) ** 2


class EDMPrecond(nn.Module):
    """D(x; σ) = c_skip x + c_out F(c_in x, c_noise) around a raw network F(x, c_noise).

    `model(x: (B, d), c_noise: (B,)) -> (B, d)`. σ_data is a buffer so it travels with
    the state dict (it is measured on the training data, not hard-coded).
    """

    def __init__(self, model: nn.Module, sigma_data: float = 1.0) -> None:
        super().__init__()
        self.model = model
        self.register_buffer("sigma_data", torch.tensor(float(sigma_data)))

    def forward(self, x: Tensor, sigma: Tensor | float, class_labels: Optional[Tensor] = None) -> Tensor:
        """x: (B, d), σ: scalar or (B,), class_labels: (B,) or None → D(x; σ[, y]): (B, d), in x's dtype.

        The labels reach the raw network only when given (`model(x, c_noise, class_labels)`), so a
        network without a label input works as before."""
        dtype = x.dtype
        x = x.to(torch.float32)
        sigma = torch.as_tensor(sigma, dtype=torch.float32, device=x.device).reshape(-1, 1)
        sd = self.sigma_data
        c = c_noise(sigma).flatten().expand(x.shape[0])
        F_x = (
            self.model(c_in(sigma, sd) * x, c)
            if class_labels is None
            else self.model(c_in(sigma, sd) * x, c, class_labels)
        )
        D_x = c_skip(sigma, sd) * x + c_out(sigma, sd) * F_x.to(torch.float32)
        return D_x.to(dtype)


def sample_training_sigma(
    batch_size: int,
    P_mean: float = LossConfig.P_mean,
    P_std: float = LossConfig.P_std,
    device: torch.device | str | None = None,
    generator: Optional[torch.Generator] = None,
) -> Tensor:
    """ln σ ~ N(P_mean, P_std²); returns σ of shape (B, 1), float32."""
    rnd_normal = torch.randn(batch_size, 1, device=device, generator=generator)
    return (rnd_normal * P_std + P_mean).exp()


__all__ = [
    "c_skip",
    "c_out",
    "c_in",
    "c_noise",
    "loss_weight",
    "EDMPrecond",
    "sample_training_sigma",
]
