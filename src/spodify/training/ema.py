"""The EMA of the weights (NVlabs/edm2's `training/phema.py` in spirit): its profile, its update, the
weights post-hoc averaging gives kept snapshots.

Two profiles (`EMAConfig`): EDM2's power function (`ema.gamma`, the default: after T steps the EMA is
the mean of the iterates θ_τ weighted ∝ τ^γ, a function of the step alone, so a resumed run continues
it exactly) or the exponential one (`ema.decay`, with an optional warm-up). The update
θ_ema ← β θ_ema + (1 − β) θ runs on every tensor pair at once (`torch._foreach_lerp_`).
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from spodify.config import EMAConfig

_DEFAULT = EMAConfig()


def ema_beta(
    t: int,
    k: int = 1,
    *,
    decay: float = _DEFAULT.decay,
    warmup: bool = _DEFAULT.warmup,
    gamma: Optional[float] = _DEFAULT.gamma,
) -> float:
    """β of the EMA update θ_ema ← β θ_ema + (1 − β) θ_t after optimiser step t (1-based), k steps
    after the previous update. The defaults are EMAConfig's (γ = 0: the plain mean of the iterates).

    gamma set: the power-function profile (EDM2, Karras et al. 2024): β = ((t − k)/t)^(γ+1) (0 at
    t ≤ k: the first update copies θ), which telescopes to θ_ema(T) = Σ_τ (τ^(γ+1) − (τ−k)^(γ+1))
    / T^(γ+1) · θ_τ over the update steps τ = k, 2k, …, T — the iterates averaged with weights ∝ τ^γ.
    gamma None: the exponential profile β = decay^k, with warm-up min(β, (1 + t)/(10 + t)).
    """
    if gamma is not None:
        return 0.0 if t <= k else ((t - k) / t) ** (gamma + 1.0)
    beta = decay**k
    return min(beta, (1 + t) / (10 + t)) if warmup else beta


def snapshot_weights(steps: Sequence[int], gamma: float) -> np.ndarray:
    """(n,) weights of snapshots at increasing optimiser steps s_1 < … < s_n under the power profile
    τ^γ: snapshot i stands for the iterates of (s_{i−1}, s_i] (s_0 = 0), so
    w_i = (s_i^(γ+1) − s_{i−1}^(γ+1)) / s_n^(γ+1); they sum to 1 (`spodify.training.posthoc_ema`)."""
    s = np.asarray(steps, dtype=np.float64)
    if s.ndim != 1 or s.size == 0 or np.any(s <= 0) or np.any(np.diff(s) <= 0):
        raise ValueError(f"snapshot steps must be positive and increasing, got {list(steps)}")
    if gamma < 0:
        raise ValueError(f"gamma must be >= 0, got {gamma}")
    edges = np.concatenate([[0.0], s]) / s[-1]
    return np.diff(edges ** (gamma + 1.0))


class WeightEMA:
    """The EMA copies of trained networks, updated together every `every` optimiser steps.

    pairs: (trained, averaged) modules with the same parameters (net → net_ema, guide → guide_ema);
    gamma, decay, warmup: the profile (`ema_beta`); every: k, the update interval.
    The tensor lists are gathered on the first update and again after `reset()` (a loaded checkpoint).
    """

    def __init__(
        self,
        pairs: Sequence[tuple[nn.Module, nn.Module]],
        *,
        gamma: Optional[float] = _DEFAULT.gamma,
        decay: float = _DEFAULT.decay,
        warmup: bool = _DEFAULT.warmup,
        every: int = _DEFAULT.update_every,
    ) -> None:
        self.pairs = list(pairs)
        self.gamma = None if gamma is None else float(gamma)
        self.decay, self.warmup, self.every = float(decay), bool(warmup), max(1, int(every))
        self.last_step: Optional[int] = (
            None  # the optimiser step of the last update (accumulation calls once per micro-batch)
        )
        self._averaged: Optional[list[Tensor]] = None
        self._sources: Optional[list[Tensor]] = None

    @classmethod
    def from_config(cls, pairs: Sequence[tuple[nn.Module, nn.Module]], ema: Any) -> "WeightEMA":
        """From an `ema` config node (EMAConfig, DictConfig or dict); a missing key takes EMAConfig's
        default, but for gamma: a config saved before ema.gamma existed trained the exponential profile."""
        get = ema.get if hasattr(ema, "get") else (lambda k, d=None: getattr(ema, k, d))
        return cls(
            pairs,
            gamma=get("gamma"),
            decay=get("decay", _DEFAULT.decay),
            warmup=get("warmup", _DEFAULT.warmup),
            every=get("update_every", _DEFAULT.update_every),
        )

    def reset(self) -> None:
        self._averaged = self._sources = None

    def beta(self, t: int) -> float:
        return ema_beta(t, self.every, decay=self.decay, warmup=self.warmup, gamma=self.gamma)

    @torch.no_grad()
    def update(self, t: int, once_per_step: bool = True) -> None:
        """θ_ema ← β θ_ema + (1 − β) θ after optimiser step t when k divides t; with once_per_step a
        second call at the same t (gradient accumulation: θ has not moved) does nothing."""
        if t % self.every:
            return
        if once_per_step:
            if t == self.last_step:
                return
            self.last_step = t
        if self._averaged is None:
            self._averaged = [p for _, avg in self.pairs for p in avg.parameters()]
            self._sources = [p for src, _ in self.pairs for p in src.parameters()]
        torch._foreach_lerp_(self._averaged, self._sources, 1.0 - self.beta(t))


__all__ = ["WeightEMA", "ema_beta", "snapshot_weights"]
