"""Normalisation into the unit cube [-0.5, 0.5]³ (DESIGN §2).

Each mesh is centred on its bounding-box centre and scaled uniformly so that its
longest side spans 1 − 2·pad. The transform is kept so that a generated or
reconstructed mesh can be mapped back to the source's frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NormalizationTransform:
    """x_normalised = (x_source − center) · scale."""

    center: tuple[float, float, float]
    scale: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(…, 3) source coordinates → normalised coordinates."""
        return (np.asarray(points, dtype=np.float64) - np.asarray(self.center)) * self.scale

    def invert(self, points: np.ndarray) -> np.ndarray:
        """(…, 3) normalised coordinates → source coordinates."""
        return np.asarray(points, dtype=np.float64) / self.scale + np.asarray(self.center)

    def to_dict(self) -> dict:
        return {"center": list(self.center), "scale": self.scale}


def normalization_transform(vertices: np.ndarray, pad: float = 0.05) -> NormalizationTransform:
    """Bounding-box centre and uniform scale so the longest side is 1 − 2·pad.

    vertices: (V, 3). Raises ValueError for a degenerate (zero-extent) box.
    """
    if not 0.0 <= pad < 0.5:
        raise ValueError(f"pad must lie in [0, 0.5), got {pad}")
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent = float((hi - lo).max())
    if not np.isfinite(extent) or extent <= 0.0:
        raise ValueError("the bounding box has zero extent")
    center = tuple(float(c) for c in (lo + hi) / 2.0)
    return NormalizationTransform(center=center, scale=(1.0 - 2.0 * pad) / extent)  # type: ignore[arg-type]
