"""evaluate.py's novelty histogram: each sample's Chamfer distance to its nearest training shape
(`spodify.metrics.novelty` computes the numbers), beside the same for held-out real shapes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from spodify.viz.figures import new_figure, save_png

SAMPLES_COLOUR, HELDOUT_COLOUR = "#d9622b", "#2b7bd9"


def novelty_histogram(
    distances: np.ndarray,
    path: str | os.PathLike[str],
    bins: int = 50,
    title: str = "Shape novelty",
    xlabel: str = "Chamfer distance to the nearest training shape",
    reference_distances: np.ndarray | None = None,
) -> Path:
    """Write a PNG histogram of novelty distances (whole or absent); returns its path.

    distances: (N,) CD values of the samples; reference_distances: the same for held-out
    real shapes, drawn beside them as densities (a copying generator sits left of them,
    a shape-breaking one right). Raises ValueError for an empty or non-finite `distances`.
    """
    d = np.asarray(distances, dtype=np.float64).ravel()
    if d.size == 0 or not np.all(np.isfinite(d)):
        raise ValueError("distances must be a non-empty finite array")
    fig = new_figure((6, 4), dpi=120)
    ax = fig.add_subplot(1, 1, 1)
    if reference_distances is None:
        ax.hist(d, bins=bins, color=SAMPLES_COLOUR, edgecolor="white")
        ax.set_ylabel("number of samples")
        ax.set_title(f"{title} (n = {d.size}, median = {np.median(d):.3g})")
    else:
        r = np.asarray(reference_distances, dtype=np.float64).ravel()
        edges = np.histogram_bin_edges(np.concatenate([d, r]), bins=bins)
        ax.hist(d, bins=edges, color=SAMPLES_COLOUR, alpha=0.65, density=True, label=f"samples (median {np.median(d):.3g})")
        ax.hist(r, bins=edges, color=HELDOUT_COLOUR, alpha=0.55, density=True, label=f"held-out shapes (median {np.median(r):.3g})")
        for v, c in ((np.median(d), SAMPLES_COLOUR), (np.median(r), HELDOUT_COLOUR)):
            ax.axvline(v, color=c, linestyle="--", linewidth=1)
        ax.set_ylabel("density")
        ax.legend()
        ax.set_title(f"{title} (n = {d.size} samples, {r.size} held-out)")
    ax.set_xlabel(xlabel)
    fig.tight_layout()
    return save_png(fig, path, dpi=120)


__all__ = ["novelty_histogram"]
