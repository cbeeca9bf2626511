"""The limiter g applied to the SDF before the wavelet transform (paper eq. 2).

tanh: g(f) = ½ tanh(k f) − ½   far outside → 0, far inside → −1, surface at −½
clip: g(f) = clip(f, −c, c)     NWD's truncation (c = 0.1), surface at 0
none: g(f) = f                  the "w/o g" ablation, surface at 0
f is the signed distance in normalised-cube units, negative inside.
"""

from __future__ import annotations

import numpy as np

from spodify.config import LIMITERS  # the choices, defined once


def _check(kind: str) -> None:
    if kind not in LIMITERS:
        raise ValueError(f"unknown limiter {kind!r}; choose one of {', '.join(LIMITERS)}")


def apply_limiter(sdf: np.ndarray, kind: str = "tanh", tanh_scale: float = 1.0, clip_value: float = 0.1) -> np.ndarray:
    """g(f) elementwise, same shape and dtype as `sdf`."""
    _check(kind)
    if kind == "tanh":
        return (0.5 * np.tanh(tanh_scale * sdf) - 0.5).astype(sdf.dtype, copy=False)
    if kind == "clip":
        return np.clip(sdf, -clip_value, clip_value)
    return sdf


def surface_level(kind: str = "tanh") -> float:
    """g(0): the iso-level of the surface in the limited field."""
    _check(kind)
    return -0.5 if kind == "tanh" else 0.0


def invert_limiter(values: np.ndarray, kind: str = "tanh", tanh_scale: float = 1.0) -> np.ndarray:
    """f from g(f) where g is invertible (tanh inside its open range, none); clip is not."""
    _check(kind)
    if kind == "tanh":
        return np.arctanh(np.clip(2.0 * values + 1.0, -1 + 1e-7, 1 - 1e-7)) / tanh_scale
    if kind == "none":
        return values
    raise ValueError("the clip limiter is not invertible away from the surface")
