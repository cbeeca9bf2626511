"""Class-conditional training (issue 28): which runs are conditional, how many labels, label dropout.

Kept apart from `spodify.training.module` so that the LightningModule only calls three functions:

  with_class_labels(cfg)              train.py, before anything is built: model.num_classes (and the
                                      guide's) from the data's categories when the run is conditional
  drop_labels(labels, p, null)        training_step: each label replaced by the null label with probability p
  batch_labels(batch)                 (α̂, labels) of a batch, labels None for a batch of α̂ alone

conditioning.enabled=null (auto) makes data.source=multi conditional and leaves every other data set
unconditional, so an existing config trains exactly as before (model.num_classes stays 0).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import torch
from omegaconf import DictConfig, OmegaConf, open_dict
from torch import Tensor

from spodify.config import cfg_value


def data_categories(cfg: Any) -> list[str]:
    """The category names a training config's data has, in label order: from artifact_dir's meta.json
    (one implicit category for an artifact without labels), else from listing data's sources (no encoding)."""
    art = cfg_value(cfg, "artifact_dir")
    if art:
        meta = json.loads((Path(art) / "meta.json").read_text())
        if meta.get("categories"):
            return list(meta["categories"])
        return ["all"]
    from spodify.data.sources import category_names, list_sources

    return category_names(list_sources(cfg_value(cfg, "data")))


def is_conditional(cfg: Any, categories: Optional[list[str]] = None) -> bool:
    """conditioning.enabled, with null read as: data.source=multi (an artifact_dir: several categories)."""
    enabled = cfg_value(cfg, "conditioning.enabled")
    if enabled is not None:
        return bool(enabled)
    if cfg_value(cfg, "artifact_dir"):
        return len(categories if categories is not None else data_categories(cfg)) > 1
    return cfg_value(cfg, "data.source") == "multi"


def with_class_labels(cfg: DictConfig) -> DictConfig:
    """cfg with model.num_classes (and guide.model.num_classes: autoguidance's guide is class-conditional
    too) set to the number of categories when the run is conditional; unchanged (num_classes 0) otherwise.
    A config that already names num_classes must agree with the data."""
    if not is_conditional(cfg):
        return cfg
    cats = data_categories(cfg)
    k = len(cats)
    given = int(cfg_value(cfg, "model.num_classes", 0) or 0)
    if given and given != k:
        raise ValueError(
            f"model.num_classes={given} but the data has {k} categories ({', '.join(cats)}): leave it 0 (train.py sets it)"
        )
    with open_dict(cfg):
        cfg.model.num_classes = k
        if cfg_value(cfg, "guide.enabled"):
            cfg.guide.model.num_classes = k
    print(
        f"[train] class-conditional on {k} categories: {', '.join(cats)} "
        f"(label dropout {float(cfg_value(cfg, 'conditioning.label_dropout', 0.0)):g})"
    )
    return cfg


def num_classes_of(net: torch.nn.Module) -> int:
    """The number of categories of an EDMPrecond or raw network (0: unconditional)."""
    inner = getattr(net, "model", net)
    return int(getattr(inner, "num_classes", 0) or 0)


def batch_labels(batch: Tensor | list | tuple) -> tuple[Tensor, Optional[Tensor]]:
    """(α̂, labels) of a batch: (rows, labels) pairs and [rows] lists alike; labels None when absent."""
    if isinstance(batch, (list, tuple)):
        return batch[0], (batch[1] if len(batch) > 1 else None)
    return batch, None


def drop_labels(labels: Tensor, p: float, null_label: int, generator: Optional[torch.Generator] = None) -> Tensor:
    """Each label replaced by `null_label` with probability p (label dropout, for the unconditional mode
    classifier-free guidance needs); p = 0 returns the labels themselves and draws nothing."""
    if p <= 0:
        return labels
    drop = torch.rand(labels.shape, device=labels.device, generator=generator) < p
    return torch.where(drop, torch.full_like(labels, int(null_label)), labels)


def training_labels(module, labels: Optional[Tensor]) -> Optional[Tensor]:
    """The labels a conditional module trains on (after dropout); None for an unconditional one."""
    k = num_classes_of(module.net)
    if k == 0 or labels is None:
        return None
    p = float(cfg_value(module.cfg, "conditioning.label_dropout", 0.0) or 0.0)
    return drop_labels(labels, p, k)


def evaluation_labels(module, labels: Optional[Tensor]) -> Optional[Tensor]:
    """The labels of a validation batch (no dropout); None for an unconditional module."""
    return labels if num_classes_of(module.net) > 0 else None


def check_categories(module, categories: list[str]) -> None:
    """A conditional module must have one label per category of its artifact."""
    k = num_classes_of(module.net)
    if k and k != len(categories):
        raise ValueError(
            f"the model has {k} class labels but the artifact has {len(categories)} categories ({', '.join(categories)})"
        )


def as_container(cfg: Any) -> dict:
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)


__all__ = [
    "batch_labels",
    "check_categories",
    "data_categories",
    "drop_labels",
    "evaluation_labels",
    "is_conditional",
    "num_classes_of",
    "training_labels",
    "with_class_labels",
]
