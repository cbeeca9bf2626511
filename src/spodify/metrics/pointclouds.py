"""Meshes -> point clouds for evaluation: area-uniform surface sampling and normalisation.

The paper's protocol (§ shape novelty, Table of quantitative results) normalises every
shape into the unit cube and compares 2048-point clouds sampled from the surfaces.

Conventions (all lengths in the mesh's own units before normalisation):

* ``normalize_unit_cube``: centre on the bounding-box centre, scale so the longest
  bounding-box side is 1, i.e. the shape fits ``[-0.5, 0.5]^3`` and touches it on its
  longest axis. This is also the cube in which PointFlow's JSD grid lives (see
  :func:`spodify.metrics.generation.jsd_between_point_cloud_sets`).
* ``normalize_unit_sphere``: centre on the mean of the points (PointFlow centres each
  shape on its point mean, ``all_points.mean(axis=1)`` in its ``datasets.py``) or on
  the bounding-box centre, then scale so the largest distance from the centre equals
  ``radius`` (1 by default). Note PointFlow's JSD grid expects radius 0.5.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import trimesh
from tqdm.auto import tqdm

__all__ = [
    "sample_surface",
    "normalize_unit_cube",
    "normalize_unit_sphere",
    "meshes_to_pointclouds",
    "mesh_pointcloud",
    "usable_pointclouds",
    "has_surface",
]

Normalization = Literal["unit_cube", "unit_sphere"] | None


def _check_mesh(mesh: trimesh.Trimesh | None, index: int | None = None) -> trimesh.Trimesh:
    where = "" if index is None else f" at index {index}"
    if mesh is None:
        raise ValueError(f"mesh{where} is None")
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"mesh{where} is a {type(mesh).__name__}, expected trimesh.Trimesh")
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise ValueError(f"mesh{where} is empty (no faces)")
    return mesh


def sample_surface(
    mesh: trimesh.Trimesh,
    n_points: int = 2048,
    seed: int | np.random.SeedSequence = 0,
) -> np.ndarray:
    """Sample points uniformly by area on a triangle mesh's surface.

    Faces are drawn with probability proportional to their area, then a point is drawn
    uniformly inside the face (``u = 1 - sqrt(r1)``, ``v = sqrt(r1) (1 - r2)``,
    ``w = sqrt(r1) r2``). Computed in float64, returned as float32.

    Args:
        mesh: a non-empty triangle mesh.
        n_points: number of points ``n``.
        seed: seed of a ``numpy.random.default_rng``; the same seed gives the same points.

    Returns:
        ``(n, 3)`` float32 points, in the mesh's units.

    Raises:
        ValueError: if the mesh is None, empty, or has zero total area.
    """
    mesh = _check_mesh(mesh)
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = float(area.sum())
    if not np.isfinite(total) or total <= 0.0:
        raise ValueError(f"mesh has zero or non-finite surface area ({total})")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area)
    face = np.searchsorted(cdf, rng.random(n_points) * cdf[-1], side="right")
    face = np.minimum(face, len(area) - 1)  # guard against the u == total edge case
    r1 = np.sqrt(rng.random(n_points))
    r2 = rng.random(n_points)
    t = tri[face]
    pts = (1.0 - r1)[:, None] * t[:, 0] + (r1 * (1.0 - r2))[:, None] * t[:, 1] + (r1 * r2)[:, None] * t[:, 2]
    return pts.astype(np.float32)


def _bbox_center_scale(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = points.min(axis=-2, keepdims=True)
    hi = points.max(axis=-2, keepdims=True)
    center = 0.5 * (lo + hi)
    extent = (hi - lo).max(axis=-1, keepdims=True)
    return center, extent


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points)
    if p.ndim not in (2, 3) or p.shape[-1] != 3 or p.shape[-2] < 1:
        raise ValueError(f"points must have shape (P, 3) or (N, P, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or inf")
    return p


def normalize_unit_cube(points: np.ndarray) -> np.ndarray:
    """Per shape: centre on the bounding-box centre, scale the longest side to 1.

    Args:
        points: ``(P, 3)`` or ``(N, P, 3)``; each shape is normalised on its own.

    Returns:
        Same shape and dtype (float arrays; integers become float64), inside
        ``[-0.5, 0.5]^3``.

    Raises:
        ValueError: if a shape has zero extent (all points equal).
    """
    p = _as_points(points)
    dtype = p.dtype if np.issubdtype(p.dtype, np.floating) else np.float64
    p64 = p.astype(np.float64)
    center, extent = _bbox_center_scale(p64)
    if np.any(extent <= 0):
        raise ValueError("a shape has zero extent; cannot scale it into the unit cube")
    return ((p64 - center) / extent).astype(dtype)


def normalize_unit_sphere(
    points: np.ndarray,
    center: Literal["mean", "bbox"] = "mean",
    radius: float = 1.0,
) -> np.ndarray:
    """Per shape: centre, then scale so the farthest point is at distance ``radius``.

    Args:
        points: ``(P, 3)`` or ``(N, P, 3)``; each shape is normalised on its own.
        center: ``"mean"`` (point mean, as PointFlow centres shapes) or ``"bbox"``
            (bounding-box centre).
        radius: target maximum distance from the centre (1 = unit sphere; use 0.5 to
            fit PointFlow's JSD grid).

    Returns:
        Same shape and dtype (floats; integers become float64).

    Raises:
        ValueError: on a zero-radius shape or an unknown ``center``.
    """
    p = _as_points(points)
    dtype = p.dtype if np.issubdtype(p.dtype, np.floating) else np.float64
    p64 = p.astype(np.float64)
    if center == "mean":
        c = p64.mean(axis=-2, keepdims=True)
    elif center == "bbox":
        c, _ = _bbox_center_scale(p64)
    else:
        raise ValueError(f"center must be 'mean' or 'bbox', got {center!r}")
    q = p64 - c
    r = np.linalg.norm(q, axis=-1, keepdims=True).max(axis=-2, keepdims=True)
    if np.any(r <= 0):
        raise ValueError("a shape has zero radius; cannot scale it into the unit sphere")
    return (q / r * radius).astype(dtype)


def has_surface(mesh: trimesh.Trimesh | None) -> bool:
    """Whether a mesh can be sampled: a trimesh with faces of non-zero total area (not None, not empty)."""
    return mesh is not None and isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) > 0 and float(mesh.area) > 0


def mesh_pointcloud(mesh: trimesh.Trimesh, n_points: int, seed: int, index: int, normalization: Normalization = "unit_cube") -> np.ndarray:
    """The evaluation cloud of one mesh: ``(n_points, 3)`` float32.

    Sampled with ``numpy.random.SeedSequence([seed, index])`` (deterministic, independent between
    indices, whatever the other meshes); ``"unit_cube"`` uses the bounding box of the mesh's faces
    (the paper normalises shapes, not samples), so the cloud lies inside ``[-0.5, 0.5]^3``;
    ``"unit_sphere"`` uses :func:`normalize_unit_sphere` on the sampled points (mean centre,
    radius 1); ``None`` keeps the mesh coordinates.
    """
    pts = sample_surface(mesh, n_points, seed=np.random.SeedSequence([seed, index]))
    if normalization == "unit_cube":
        used = np.asarray(mesh.vertices, dtype=np.float64)[np.unique(np.asarray(mesh.faces))]
        center, extent = _bbox_center_scale(used)
        if extent.item() <= 0:
            raise ValueError("zero extent")
        pts = ((pts.astype(np.float64) - center) / extent).astype(np.float32)
    elif normalization == "unit_sphere":
        pts = normalize_unit_sphere(pts)
    return pts


def _check_args(normalization: Normalization, seed: int) -> None:
    if normalization not in ("unit_cube", "unit_sphere", None):
        raise ValueError(f"unknown normalization {normalization!r}; choose unit_cube or unit_sphere")
    if seed < 0:
        raise ValueError("seed must be a non-negative integer")


def usable_pointclouds(
    meshes: Sequence[trimesh.Trimesh | None],
    n_points: int = 2048,
    seed: int = 0,
    normalization: Normalization = "unit_cube",
    first_index: int = 0,
    progress: bool = False,
    desc: str = "sampling",
) -> tuple[np.ndarray, list[int]]:
    """The clouds (K, P, 3) float32 of the meshes that have a surface, and their indices in `meshes`.

    Meshes that are None, empty or of zero area (a generated shape that decoded to nothing) are
    left out, not raised. Mesh ``j`` is the ``first_index + j``-th of its set (`mesh_pointcloud`'s
    index), so a set sampled in chunks gets the same clouds as in one call.
    """
    _check_args(normalization, seed)
    clouds, keep = [], []
    for j, mesh in enumerate(tqdm(meshes, desc=desc, unit="mesh", disable=not progress)):  # one read of each mesh
        if has_surface(mesh):
            clouds.append(mesh_pointcloud(mesh, n_points, seed, first_index + j, normalization))
            keep.append(j)
    out = np.stack(clouds) if clouds else np.empty((0, n_points, 3), dtype=np.float32)
    return out, keep


def meshes_to_pointclouds(
    meshes: Sequence[trimesh.Trimesh | None],
    n_points: int = 2048,
    seed: int = 0,
    normalization: Normalization = "unit_cube",
    progress: bool = True,
) -> np.ndarray:
    """Sample every mesh and normalise each cloud: the evaluation protocol in one call
    (`mesh_pointcloud` for mesh ``i`` with index ``i``; evaluate.py samples through
    `usable_pointclouds`, the same clouds with unusable meshes left out instead of raised).

    Args:
        meshes: sequence of ``N`` triangle meshes.
        n_points: points per cloud ``P``.
        seed: base seed.
        normalization: ``"unit_cube"``, ``"unit_sphere"`` or ``None``.
        progress: show a tqdm progress bar.

    Returns:
        ``(N, P, 3)`` float32.

    Raises:
        ValueError: naming the index of the first None, empty or zero-area mesh.
    """
    _check_args(normalization, seed)
    out = np.empty((len(meshes), n_points, 3), dtype=np.float32)
    for i, mesh in enumerate(tqdm(meshes, desc="sampling", unit="mesh", disable=not progress)):
        mesh = _check_mesh(mesh, i)
        try:
            out[i] = mesh_pointcloud(mesh, n_points, seed, i, normalization)
        except ValueError as e:
            raise ValueError(f"mesh at index {i}: {e}") from e
    return out
