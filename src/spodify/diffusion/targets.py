"""The `_target_`s a config may name: our networks and the optimizers we support, nothing else.

A checkpoint carries its run's config, and loading it builds the network that config names by
`_target_`. People share checkpoints, so a `_target_` is checked against these allow-lists as a
string, before anything is imported or called: a checkpoint naming `os.system` (or any other
callable, at any depth of the config) is refused with the key and the target it named.

  NETWORK_TARGETS    model._target_, guide.model._target_ (spodify.diffusion.denoiser's networks)
  OPTIMIZER_TARGETS  optim._target_ (torch.optim)
  SCHEDULER_TARGETS  scheduler._target_ (spodify.training.schedule)
  check_target(target, key, allowed, where)   one `_target_`
  check_config_targets(cfg, where)            every `_target_` in a training config, nested ones included
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

NETWORK_TARGETS = ("spodify.diffusion.denoiser.MLPDenoiser",)
OPTIMIZER_TARGETS = ("torch.optim.AdamW", "torch.optim.Adam", "torch.optim.SGD")
SCHEDULER_TARGETS = ("spodify.training.schedule.WarmupStableDecay",)
# Which allow-list each `_target_` of a training config answers to (its dotted key without "._target_").
TARGETS_BY_KEY: dict[str, tuple[str, ...]] = {
    "model": NETWORK_TARGETS,
    "guide.model": NETWORK_TARGETS,
    "optim": OPTIMIZER_TARGETS,
    "scheduler": SCHEDULER_TARGETS,
}


class ForbiddenTargetError(ValueError):
    """A config names a `_target_` outside the allow-list (raised before any import)."""


def check_target(target: Any, key: str, allowed: tuple[str, ...], where: str = "config") -> str:
    """`target` as a string if it is one of `allowed`; else ForbiddenTargetError naming `where`, `key` and the target."""
    if isinstance(target, str) and target in allowed:
        return target
    raise ForbiddenTargetError(
        f"{where}: {key}={target!r} is not an allowed target; refused without importing it. "
        f"Allowed here: {', '.join(allowed) or 'none'}"
    )


def _targets(node: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted key of the node, its `_target_`) for every mapping in `node` that has one, at any depth."""
    if isinstance(node, Mapping):
        for k, v in node.items():
            here = f"{prefix}.{k}" if prefix else str(k)
            if k == "_target_":
                yield prefix, v
            else:
                yield from _targets(v, here)
    elif isinstance(node, Sequence) and not isinstance(node, (str, bytes)):  # list, tuple, ListConfig
        for i, v in enumerate(node):
            yield from _targets(v, f"{prefix}[{i}]")


def check_config_targets(cfg: Any, where: str = "config") -> None:
    """Refuse a training config (a dict or DictConfig) if any `_target_` in it, at any depth, is not on the
    allow-list of its key (`TARGETS_BY_KEY`; a `_target_` anywhere else is refused outright).
    A DictConfig is a Mapping (and a ListConfig a Sequence), so both are walked as they are."""
    for key, target in _targets(cfg):
        check_target(target, f"{key}._target_" if key else "_target_", TARGETS_BY_KEY.get(key, ()), where)


__all__ = ["ForbiddenTargetError", "NETWORK_TARGETS", "OPTIMIZER_TARGETS", "SCHEDULER_TARGETS", "TARGETS_BY_KEY", "check_config_targets", "check_target"]
