"""The learning-rate schedule, built by `_target_` as a partial beside the optimizer (`scheduler.*`,
`SchedulerConfig`; lightning-hydra-template's split): linear warm-up, constant, linear decay to 0
over the last steps of trainer.max_steps (warmup-stable-decay)."""

from __future__ import annotations

from typing import Callable, Optional

import torch

from spodify.config import SchedulerConfig

_DEFAULT = SchedulerConfig()


def lr_factor(
    step: int, max_steps: int, warmup_steps: int = _DEFAULT.warmup_steps, decay_steps: int = _DEFAULT.decay_steps
) -> float:
    """Learning-rate multiplier at optimiser step ``step`` (0-based): linear warm-up over the
    first ``warmup_steps``, constant, then linear decay to 0 over the last ``decay_steps`` of
    ``max_steps`` (``decay_steps = 0``: constant to the end)."""
    f = min(1.0, (step + 1) / warmup_steps) if warmup_steps > 0 else 1.0
    if decay_steps > 0 and max_steps > 0:
        f *= min(1.0, max(0.0, (max_steps - step) / decay_steps))
    return f


class WarmupStableDecay(torch.optim.lr_scheduler.LambdaLR):
    """`lr_factor` as a scheduler stepped every optimiser step (Lightning's interval "step").

    optimizer: the optimizer it scales; max_steps: trainer.max_steps (needed by a decay);
    step_of(n): the optimiser step at the scheduler's n-th call — the module passes the trainer's
    global step, so a run resumed from a checkpoint saved without this schedule still decays at the
    right steps (default: n).
    """

    def __init__(
        self,
        optimizer: torch.optim.Optimizer,
        max_steps: int = 0,
        warmup_steps: int = _DEFAULT.warmup_steps,
        decay_steps: int = _DEFAULT.decay_steps,
        step_of: Optional[Callable[[int], int]] = None,
    ) -> None:
        if decay_steps > 0 and max_steps <= 0:
            raise ValueError("scheduler.decay_steps needs trainer.max_steps > 0 (the decay ends at max_steps)")
        self.warmup_steps, self.decay_steps, self.max_steps = int(warmup_steps), int(decay_steps), int(max_steps)
        at = step_of or (lambda n: n)
        super().__init__(optimizer, lambda n: lr_factor(at(n), self.max_steps, self.warmup_steps, self.decay_steps))

    @property
    def constant(self) -> bool:
        """No warm-up and no decay: the factor is 1 at every step."""
        return self.warmup_steps <= 0 and self.decay_steps <= 0


__all__ = ["WarmupStableDecay", "lr_factor"]
