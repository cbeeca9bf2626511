"""The training log without per-step host syncs: running sums in one on-device vector, sent to the
logger once per interval (`monitor.log_every_n_steps`), all-reduced once per interval under DDP.

`TrainingSums` holds the vector, laid out as `SumSlots`, and turns an interval's sums into the
means TensorBoard gets (train/loss, train/loss_alpha, train/loss_basis, train_loss_by_sigma/<bin>,
train/grad_norm, train/guide_loss). The σ bins are equal-probability bins of the training
distribution ln σ ~ N(P_mean, P_std²) (`sigma_bin_edges`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any, Optional

import torch
from torch import Tensor


def sigma_bin_edges(P_mean: float, P_std: float, bins: int) -> Tensor:
    """Inner edges of `bins` equal-probability bins of ln σ ~ N(P_mean, P_std²): (bins − 1,)."""
    nd = NormalDist(P_mean, P_std)
    return torch.tensor([nd.inv_cdf(k / bins) for k in range(1, bins)], dtype=torch.float32)


def sigma_bin_names(edges: Tensor) -> list[str]:
    """ "lo-hi" in σ units for each bin of the inner edges `edges` (in ln σ)."""
    e = [-math.inf] + edges.tolist() + [math.inf]
    return [f"{math.exp(a):.3g}-{math.exp(b):.3g}" for a, b in zip(e[:-1], e[1:])]


@dataclass(frozen=True)
class SumSlots:
    """Where each running sum sits in the on-device training vector (`TrainingSums.acc`, float32).

    One vector so that a logging interval costs one host sync (and one all-reduce under DDP).
    """

    bins: int  # σ bins (monitor.sigma_bins)
    LOSS = 0  # Σ L over samples
    LOSS_ALPHA = 1  # Σ L_α over samples
    LOSS_BASIS = 2  # Σ L_C over samples

    @property
    def loss_by_sigma(self) -> slice:  # Σ L of the samples in each σ bin
        return slice(3, 3 + self.bins)

    @property
    def count_by_sigma(self) -> slice:  # number of samples in each σ bin
        return slice(3 + self.bins, 3 + 2 * self.bins)

    @property
    def grad_norm(self) -> int:  # Σ ‖g‖ over optimiser steps
        return 3 + 2 * self.bins

    @property
    def guide_loss(self) -> int:  # Σ L of the autoguidance guide over samples (0 without one)
        return 4 + 2 * self.bins

    @property
    def size(self) -> int:
        return 5 + 2 * self.bins


class TrainingSums:
    """One logging interval's sums: `acc` (laid out as `slots`), the optimiser steps and samples in it."""

    def __init__(self, bins: int, guide: bool) -> None:
        self.slots = SumSlots(bins)
        self.guide = guide
        self.acc: Optional[Tensor] = None
        self.steps = 0
        self.count = 0

    def add(self, terms, edges: Tensor) -> None:
        """Add one step's loss terms (`LossTerms`), per σ bin of `edges` too (no host sync)."""
        slots = self.slots
        L = terms.loss.detach()
        if self.acc is None:
            self.acc = torch.zeros(slots.size, device=L.device, dtype=torch.float32)
        elif self.acc.device != L.device:  # restored from a checkpoint (CPU) or moved: keep the sums
            self.acc = self.acc.to(L.device)
        acc = self.acc
        idx = torch.bucketize(terms.sigma.detach().log(), edges)
        acc[slots.LOSS : slots.LOSS_BASIS + 1] += torch.stack(
            [L.sum(), terms.loss_alpha.detach().sum(), terms.loss_basis.detach().sum()]
        )
        self.count += L.numel()
        acc[slots.loss_by_sigma].index_add_(0, idx, L)
        acc[slots.count_by_sigma].index_add_(0, idx, torch.ones_like(L))
        self.steps += 1

    def add_at(self, slot: int, value: Tensor) -> None:
        """Add `value` (a 0-d tensor) at `slot` (grad_norm, guide_loss) once the interval has begun."""
        if self.acc is not None:
            self.acc[slot] += value

    def means(self, sums: list[float], world: int, names: list[str]) -> dict[str, float]:
        """The means logged for one interval, from its sums (added over `world` ranks); names: the σ bins'."""
        slots = self.slots
        n = max(self.count * world, 1)  # equal batches on every rank (DeviceBatches / DistributedSampler)
        metrics = {
            "train/loss": sums[slots.LOSS] / n,
            "train/loss_alpha": sums[slots.LOSS_ALPHA] / n,
            "train/loss_basis": sums[slots.LOSS_BASIS] / n,
        }
        for name, s, k in zip(names, sums[slots.loss_by_sigma], sums[slots.count_by_sigma]):
            if k > 0:
                metrics[f"train_loss_by_sigma/{name}"] = s / k
        if self.guide:
            metrics["train/guide_loss"] = sums[slots.guide_loss] / n
        grad_norm = sums[slots.grad_norm] / world  # the same on every rank (gradients are all-reduced)
        if grad_norm > 0:
            metrics["train/grad_norm"] = grad_norm / self.steps
        return metrics

    def reset(self) -> None:
        if self.acc is not None:
            self.acc.zero_()
        self.steps = self.count = 0

    def state(self) -> dict[str, Any]:
        """The interval in progress, for a checkpoint (a resumed run logs the same means at the same steps)."""
        return {
            "acc": None if self.acc is None else self.acc.detach().cpu().clone(),
            "steps": self.steps,
            "count": self.count,
        }

    def load_state(self, state: Optional[dict[str, Any]]) -> None:
        if state is not None and state.get("acc") is not None:
            self.acc, self.steps, self.count = state["acc"].clone(), int(state["steps"]), int(state["count"])


__all__ = ["SumSlots", "TrainingSums", "sigma_bin_edges", "sigma_bin_names"]
