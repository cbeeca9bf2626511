"""Mesh-level quality of generated shapes: connectivity, watertightness, floaters.

Definitions (per mesh, after merging duplicate vertices on a copy, so triangle soups
are judged by geometry, not by their vertex list, and dropping the faces that merging
collapsed — two corners on one point: a segment with no area. Marching cubes makes those
wherever the field equals the level on a grid point, a few per 64³ chair and tens per 256³
one; counted, each was a component of its own, and a whole chair read as 13 pieces):

* **components**: connected components of faces that share an edge (trimesh's
  ``face_adjacency``); faces meeting only at a vertex are separate components.
* **watertight**: every edge is used by exactly two faces (trimesh's
  ``is_watertight``).
* **floater**: a component whose size is below ``floater_fraction`` of the largest
  component's size, where size is the enclosed volume if every component is closed
  and the surface area otherwise (one unit for all components of a mesh).
* ``None`` or face-less meshes (failed decodes) count as 0 components, not
  watertight, not single-component, no floaters, and are counted in ``n_empty``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from spodify.data.meshio import drop_collapsed_faces

__all__ = ["mesh_quality", "mesh_quality_row", "quality_summary", "mesh_components"]


def mesh_components(mesh: trimesh.Trimesh, floater_fraction: float = 0.01) -> dict[str, Any]:
    """Component statistics of one mesh.

    Args:
        mesh: a triangle mesh.
        floater_fraction: relative size below which a component is a floater.

    Returns:
        dict with ``n_components`` (int), ``watertight`` (bool), ``sizes`` ((C,) float64
        volumes or areas, largest first), ``size_kind`` (``"volume"`` or ``"area"``),
        ``closed`` ((C,) bool per component, same order), ``n_floaters`` (int).
    """
    m = drop_collapsed_faces(trimesh.Trimesh(vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces), process=True))
    nf = len(m.faces)
    if nf == 0:
        return {"n_components": 0, "watertight": False, "sizes": np.zeros(0), "size_kind": "area",
                "closed": np.zeros(0, dtype=bool), "n_floaters": 0}
    adj = np.asarray(m.face_adjacency, dtype=np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(nf, nf))
    n_comp, label = connected_components(graph, directed=False)
    # per-component closedness: every edge of the component used exactly twice
    bad_edge = edge_use_counts(m.edges_sorted, len(m.vertices)) != 2
    open_comp = np.zeros(n_comp, dtype=bool)
    open_comp[label[m.edges_face[bad_edge]]] = True
    closed = ~open_comp
    tri = m.triangles
    area = np.bincount(label, weights=m.area_faces, minlength=n_comp)
    if closed.all():
        signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
        sizes = np.abs(np.bincount(label, weights=signed, minlength=n_comp))
        kind = "volume"
    else:
        sizes, kind = area, "area"
    order = np.argsort(-sizes, kind="stable")
    sizes, closed = sizes[order], closed[order]
    n_floaters = int((sizes < floater_fraction * sizes[0]).sum()) if n_comp > 1 else 0
    return {"n_components": int(n_comp), "watertight": bool(m.is_watertight), "sizes": sizes,
            "size_kind": kind, "closed": closed, "n_floaters": n_floaters}


def edge_use_counts(edges_sorted: np.ndarray, n_vertices: int) -> np.ndarray:
    """How many faces use each edge: (E,) int64 for edges_sorted (E, 2), each row (a, b) with a <= b.

    The count of `np.unique(edges_sorted, axis=0, return_inverse=True, return_counts=True)`, on int64
    keys a * n_vertices + b: 12x faster at 256³ (0.04 s against 0.48 s for ~600 000 edges), where the
    void-row sort was most of the evaluation's mesh-quality time."""
    e = np.asarray(edges_sorted, dtype=np.int64).reshape(-1, 2)
    _, inverse, counts = np.unique(e[:, 0] * np.int64(max(1, n_vertices)) + e[:, 1], return_inverse=True, return_counts=True)
    return counts[inverse.ravel()]


def mesh_quality_row(mesh: trimesh.Trimesh | None, floater_fraction: float = 0.01) -> tuple[int, bool, int, bool]:
    """(components, watertight, floaters, empty) of one mesh; (0, False, 0, True) for None or a face-less mesh.

    One row of `mesh_quality`, so a set can be judged one mesh at a time (at 256³ a few hundred
    decoded meshes do not fit in memory together) and summed with `quality_summary`."""
    if mesh is None or len(mesh.faces) == 0:
        return 0, False, 0, True
    st = mesh_components(mesh, floater_fraction)
    return st["n_components"], st["watertight"], st["n_floaters"], False


def quality_summary(rows: Sequence[tuple[int, bool, int, bool]]) -> dict[str, Any]:
    """`mesh_quality`'s summary of per-mesh rows from `mesh_quality_row` (at least one)."""
    if len(rows) == 0:
        raise ValueError("mesh_quality needs at least one mesh")
    comps = [int(r[0]) for r in rows]
    tight = [bool(r[1]) for r in rows]
    floaters = [int(r[2]) for r in rows]
    c = np.asarray(comps)
    return {
        "single_component": 100.0 * float((c == 1).mean()),
        "watertight": 100.0 * float(np.mean(tight)),
        "mean_components": float(c.mean()),
        "with_floaters": 100.0 * float((np.asarray(floaters) > 0).mean()),
        "n_meshes": len(rows),
        "n_empty": int(sum(bool(r[3]) for r in rows)),
        "components": comps,
        "is_watertight": tight,
        "floaters": floaters,
    }


def mesh_quality(meshes: Iterable[trimesh.Trimesh | None], floater_fraction: float = 0.01) -> dict[str, Any]:
    """Quality summary over meshes, read one at a time (a lazy sequence never holds them all).

    Args:
        meshes: ``N`` meshes (``None`` / empty allowed, see module docstring).
        floater_fraction: relative size below which a component is a floater.

    Returns:
        dict with ``single_component`` (% of meshes with exactly one component),
        ``watertight`` (%), ``mean_components``, ``with_floaters`` (% of meshes with at
        least one floater), ``n_meshes``, ``n_empty``, and per-mesh lists
        ``components`` (list[int]), ``is_watertight`` (list[bool]), ``floaters``
        (list[int], floater count per mesh).
    """
    if not 0.0 <= floater_fraction < 1.0:
        raise ValueError("floater_fraction must be in [0, 1)")
    return quality_summary([mesh_quality_row(m, floater_fraction) for m in meshes])
