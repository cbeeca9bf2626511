"""The raw network F(c_in x, c_noise): a residual MLP on d-dimensional spectral features.

The paper replaces DDPM's convolutions with dense layers; this is the modern form of
that (DiT-style adaptive layer norm, zero-initialised residual branches):

    e   = MLP(features(c_noise))                              noise embedding (B, E)
    h   = W_in x                                              (B, w)
    h  += W₂ dropout(SiLU(W₁ SiLU(LN(h)(1 + a_k) + b_k)))     k = 1..depth, [a_k, b_k] = M_k e
    F   = W_out LN(h)                                         (B, d), W_out and each W₂ start at 0

so at initialisation F ≡ 0 and D(x; σ) = c_skip x. The modulation layers M_k of all
blocks are one Linear (E → depth·2w): one matmul per step instead of `depth`.

Class-conditional (num_classes = K > 0), as EDM's `class_labels`: a label embedding is added to
the noise features before the embedding MLP,

    e   = MLP(features(c_noise) + L[y])                       L: (K + 1, E), row K the null label

so one network serves K categories and, trained with label dropout, the unconditional mixture
(y = K, or labels None). num_classes = 0 builds no embedding: the same parameters, the same random
initialisation and the same outputs as before labels existed (the embedding is created last).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as Fn
from torch import Tensor, nn

from spodify.config import ModelConfig

_DEFAULT = ModelConfig()  # the defaults live in one place: config.ModelConfig (model=mlp selects them as they are)


class FourierFeatures(nn.Module):
    """Random Fourier features of a scalar: [cos 2π f c, sin 2π f c], f ~ N(0, scale²). (B,) → (B, n)."""

    def __init__(self, num_channels: int, scale: float = 1.0) -> None:
        super().__init__()
        self.register_buffer("freqs", torch.randn(num_channels // 2) * scale)

    def forward(self, c: Tensor) -> Tensor:
        x = c.to(self.freqs.dtype).outer(2 * math.pi * self.freqs)
        return torch.cat([x.cos(), x.sin()], dim=1)


class PositionalFeatures(nn.Module):
    """Transformer sinusoidal features of a scalar, frequencies (1/max_positions)^(k/(n/2)). (B,) → (B, n)."""

    def __init__(self, num_channels: int, max_positions: int = 10000) -> None:
        super().__init__()
        half = num_channels // 2
        self.register_buffer("freqs", (1 / max_positions) ** (torch.arange(half, dtype=torch.float32) / half))

    def forward(self, c: Tensor) -> Tensor:
        x = c.to(self.freqs.dtype).outer(self.freqs)
        return torch.cat([x.cos(), x.sin()], dim=1)


class ResidualBlock(nn.Module):
    """h + W₂ dropout(SiLU(W₁ SiLU(LN(h)(1 + a) + b))), W₂ zero-initialised. (B, w) → (B, w)."""

    def __init__(self, width: int, hidden: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width, elementwise_affine=False)
        self.fc1 = nn.Linear(width, hidden)
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        self.fc2 = nn.Linear(hidden, width)
        nn.init.zeros_(self.fc2.weight)
        nn.init.zeros_(self.fc2.bias)

    def forward(self, h: Tensor, scale: Tensor, shift: Tensor) -> Tensor:
        y = Fn.silu(torch.addcmul(shift, self.norm(h), 1 + scale))
        y = self.fc2(self.dropout(Fn.silu(self.fc1(y))))
        return h + y


class MLPDenoiser(nn.Module):
    """F(x, c_noise) for x: (B, d), c_noise: (B,) → (B, d).

    d: feature dimension; width w and depth of the residual trunk; emb_dim E of the
    noise embedding; mlp_ratio sets each block's hidden width (w · mlp_ratio);
    embedding: "fourier" (scale `fourier_scale`) or "positional"; num_classes: K > 0 for a
    class-conditional network (`forward(x, c_noise, class_labels)`, labels in 0..K, K the null
    label), 0 for an unconditional one.
    """

    def __init__(
        self,
        d: int,
        width: int = _DEFAULT.width,
        depth: int = _DEFAULT.depth,
        emb_dim: int = _DEFAULT.emb_dim,
        dropout: float = _DEFAULT.dropout,
        mlp_ratio: float = _DEFAULT.mlp_ratio,
        embedding: str = _DEFAULT.embedding,
        fourier_scale: float = _DEFAULT.fourier_scale,
        num_classes: int = _DEFAULT.num_classes,
    ) -> None:
        super().__init__()
        self.d, self.width, self.depth = d, width, depth
        if embedding == "fourier":
            self.features = FourierFeatures(emb_dim, scale=fourier_scale)
        elif embedding == "positional":
            self.features = PositionalFeatures(emb_dim)
        else:
            raise ValueError(f"model.embedding must be 'fourier' or 'positional', got {embedding!r}")
        self.emb = nn.Sequential(nn.Linear(emb_dim, emb_dim), nn.SiLU(), nn.Linear(emb_dim, emb_dim), nn.SiLU())
        self.modulation = nn.Linear(emb_dim, depth * 2 * width)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)
        self.inp = nn.Linear(d, width)
        hidden = int(round(width * mlp_ratio))
        self.blocks = nn.ModuleList(ResidualBlock(width, hidden, dropout) for _ in range(depth))
        self.out_norm = nn.LayerNorm(width)
        self.out = nn.Linear(width, d)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.num_classes = int(num_classes)
        if self.num_classes < 0:
            raise ValueError(f"num_classes must be >= 0, got {num_classes}")
        # last, so that num_classes = 0 draws the same initial weights as a network without labels
        self.label_emb = nn.Embedding(self.num_classes + 1, emb_dim) if self.num_classes > 0 else None

    @property
    def null_label(self) -> int:
        """The label that means "no category" (the unconditional mode learnt by label dropout)."""
        return self.num_classes

    def forward(self, x: Tensor, c_noise: Tensor, class_labels: Tensor | None = None) -> Tensor:
        feats = self.features(c_noise)
        if self.label_emb is not None:
            if class_labels is None:
                class_labels = torch.full((x.shape[0],), self.num_classes, dtype=torch.long, device=x.device)
            feats = feats + self.label_emb(
                class_labels.to(device=x.device, dtype=torch.long).reshape(-1).expand(x.shape[0])
            )
        elif class_labels is not None:
            raise ValueError("class_labels given to an unconditional network (num_classes=0)")
        e = self.emb(feats)
        mods = self.modulation(e).chunk(2 * self.depth, dim=1)
        h = self.inp(x)
        for k, block in enumerate(self.blocks):
            h = block(h, mods[2 * k], mods[2 * k + 1])
        return self.out(self.out_norm(h))


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


__all__ = ["FourierFeatures", "PositionalFeatures", "ResidualBlock", "MLPDenoiser", "count_parameters"]
