"""The confusion check of a class-conditional generator (issue 28): a nearest-reference classifier.

Each sample, asked for as category c, is given the category of its nearest reference shape by
Chamfer distance (the PointFlow CD of `spodify.metrics.chamfer`, over the references of every
category) — the category whose references come closest. `category_accuracy` of c is the share of
c's samples that land nearest to a reference of c; the confusion matrix counts asked (rows) against
landed (columns). On the references themselves (leave-one-out) the same rule says how separable the
categories are at all, the ceiling the samples can be read against.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np


def nearest_reference_classes(
    sample_pc: np.ndarray, ref_pc: np.ndarray, ref_labels: Sequence[int], **search
) -> tuple[np.ndarray, np.ndarray]:
    """(predicted label, CD to the nearest reference) of every sample cloud: the label of its nearest
    reference cloud (lowest index on ties). `search`: `spodify.metrics.novelty`'s keyword arguments."""
    from spodify.metrics import novelty

    if len(sample_pc) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    nn = novelty(np.asarray(sample_pc, np.float32), np.asarray(ref_pc, np.float32), **search)
    labels = np.asarray(ref_labels, dtype=np.int64)
    return labels[np.asarray(nn["indices"], dtype=np.int64)], np.asarray(nn["distances"], dtype=np.float64)


def category_accuracy(asked: Sequence[int], landed: Sequence[int], categories: Sequence[str]) -> dict:
    """{"per_category": {name: accuracy %}, "accuracy": % over all samples, "confusion": K × K counts
    (rows: asked, columns: landed), "categories": names}; a category with no samples has accuracy None."""
    asked, landed = np.asarray(asked, dtype=np.int64), np.asarray(landed, dtype=np.int64)
    k = len(categories)
    conf = np.zeros((k, k), dtype=np.int64)
    np.add.at(conf, (asked, landed), 1)
    per: dict[str, Optional[float]] = {}
    for i, name in enumerate(categories):
        n = int(conf[i].sum())
        per[str(name)] = 100.0 * conf[i, i] / n if n else None
    total = int(conf.sum())
    return {
        "per_category": per,
        "accuracy": 100.0 * float(np.trace(conf)) / total if total else None,
        "confusion": conf.tolist(),
        "categories": [str(c) for c in categories],
    }


def classify_samples(
    sample_pc: np.ndarray,
    asked: Sequence[int],
    ref_pc: np.ndarray,
    ref_labels: Sequence[int],
    categories: Sequence[str],
    **search,
) -> dict:
    """`category_accuracy` of samples (clouds, with the label each was asked for) by `nearest_reference_classes`."""
    landed, dist = nearest_reference_classes(sample_pc, ref_pc, ref_labels, **search)
    out = category_accuracy(asked, landed, categories)
    out["landed"] = landed.tolist()
    return out


__all__ = ["category_accuracy", "classify_samples", "nearest_reference_classes"]
