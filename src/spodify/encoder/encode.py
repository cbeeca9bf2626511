"""One mesh through the encoder: normalise → SDF (R³) → limiter g → DWT low-pass (c³) → store row.

  encoder_settings(encoder_cfg)      the settings that determine a row (and its store)
  encode_mesh(mesh, settings)        one mesh → (m,) coefficients and its normalisation
  store_for(encoder_cfg, cache_dir)  the coefficient store of those settings
  project_meshes(meshes, artifact)   α = C V_d of meshes not necessarily in the basis

Many meshes in parallel, the SVD and the artifact: `spodify.pipeline.prepare`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np
import trimesh

from spodify.config import cfg_value
from spodify.data.meshio import MeshError
from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.basis import project
from spodify.encoder.limiter import apply_limiter
from spodify.encoder.normalize import NormalizationTransform, normalization_transform
from spodify.encoder.sdf import unsigned_and_inside
from spodify.encoder.store import CoefficientStore, settings_hash
from spodify.encoder.wavelet import dwt_lowpass

# Bump when the encoder's numerics change: old store rows are then never reused (history: docs/encoder.md).
ENCODER_VERSION = 6
_KIND = {"tanh": 0, "clip": 1, "none": 2}  # `field_kernels.signed_limited`'s codes of the limiters
ROW_SETTINGS = ("resolution", "pad", "limiter", "tanh_scale", "clip_value", "wavelet", "wavelet_mode")


def encoder_settings(encoder_cfg) -> dict:
    """The settings that determine a store row (everything but workers/backend/max_rank)."""
    s = {k: cfg_value(encoder_cfg, k) for k in ROW_SETTINGS}
    s["version"] = ENCODER_VERSION
    return s


def limited_field(mesh: trimesh.Trimesh, settings: dict) -> tuple[np.ndarray, NormalizationTransform]:
    """g(SDF) on the R³ grid of the normalised mesh, float32 (R, R, R), and the transform.

    The sign and the limiter are one compiled pass over the unsigned distance
    (`field_kernels.signed_limited`), equal to `apply_limiter(sdf_grid(...))` to float32
    round-off (the tanh within 2.7e-7; tests/test_limiter.py)."""
    from spodify.encoder.field_kernels import any_inside_off_surface, signed_limited

    transform = normalization_transform(mesh.vertices, settings["pad"])
    dist, inside = unsigned_and_inside(transform.apply(mesh.vertices), mesh.faces, settings["resolution"])
    if settings["limiter"] not in _KIND:
        apply_limiter(dist[:1, :1, :1], settings["limiter"])  # raises, naming the choices
    flat, flat_in = dist.reshape(-1), inside.reshape(-1)
    if not any_inside_off_surface(flat, flat_in):
        raise MeshError("", f"no interior at resolution {settings['resolution']} (an open sheet, or thinner than a voxel)")
    signed_limited(flat, flat_in, _KIND[settings["limiter"]], settings["tanh_scale"], settings["clip_value"], flat)
    return dist, transform


def encode_mesh(mesh: trimesh.Trimesh, settings: dict) -> tuple[np.ndarray, NormalizationTransform]:
    """One mesh → flattened low-pass coefficients (m,) float32, and its normalisation."""
    field_, transform = limited_field(mesh, settings)
    coeffs = dwt_lowpass(field_, settings["wavelet"], settings["wavelet_mode"])
    if not np.all(np.isfinite(coeffs)):  # never let one NaN poison every α of the artifact
        raise MeshError("", f"{int((~np.isfinite(field_)).sum())} SDF samples are not finite")
    return coeffs.reshape(-1).astype(np.float32), transform


def store_for(encoder_cfg, cache_dir: str | Path) -> CoefficientStore:
    settings = encoder_settings(encoder_cfg)
    return CoefficientStore(Path(cache_dir) / "stores" / settings_hash(settings)[:16], settings)


def project_meshes(meshes: Iterable[trimesh.Trimesh], artifact: SpectralArtifact, d: int | None = None) -> np.ndarray:
    """Spectral features α = C V_d (k × d) of meshes not necessarily in the basis."""
    settings = artifact.meta["row_settings"]
    rows = [encode_mesh(m, settings)[0] for m in meshes]
    return project(np.stack(rows), artifact.basis(d))
