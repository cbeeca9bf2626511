"""Loading meshes from the wild, with a clear reason for every rejection.

Every check that a downstream library would fail on deep inside (no faces, NaN
vertices, zero extent, unreadable bytes) is done here, up front, and reported as a
`MeshError` naming the file and the reason.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from spodify.io import atomic_path

MESH_SUFFIXES = (".obj", ".off", ".ply", ".stl", ".glb", ".gltf")


class MeshError(ValueError):
    """A mesh that cannot be encoded; `reason` is a short human-readable cause."""

    def __init__(self, source: str, reason: str) -> None:
        super().__init__(f"{source}: {reason}")
        self.source = source
        self.reason = reason


def validate_mesh(mesh: trimesh.Trimesh, source: str) -> trimesh.Trimesh:
    """Drop unused/degenerate parts; raise MeshError if nothing encodable is left."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    if len(v) == 0:
        raise MeshError(source, "empty mesh: no vertices")
    if len(f) == 0:
        raise MeshError(source, "no faces (a point cloud or an edge list, not a surface)")
    if not np.all(np.isfinite(v)):
        raise MeshError(source, f"{int((~np.isfinite(v)).any(axis=1).sum())} vertices are NaN or infinite")
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(source, "faces index vertices that do not exist")
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    area = mesh.area_faces
    mesh.update_faces(area > 0)
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise MeshError(source, "zero area: every face is degenerate")
    extent = mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)
    if float(extent.max()) <= 0.0:
        raise MeshError(source, "zero extent: all vertices coincide")
    if float(extent.min()) <= 1e-9 * float(extent.max()):
        raise MeshError(source, "zero volume: the mesh is flat (one bounding-box side is zero)")
    return mesh


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read a mesh file (obj, off, ply, stl, glb) into one triangle mesh, validated.

    Scenes (several geometries, e.g. glb or multi-object obj) are concatenated.
    Raises MeshError with the file and the reason on any failure.
    """
    path = Path(path)
    source = str(path)
    if not path.is_file():
        raise MeshError(source, "file does not exist")
    if path.stat().st_size == 0:
        raise MeshError(source, "empty file (0 bytes)")
    try:
        loaded = trimesh.load(path, force="mesh", process=False, skip_materials=True)
    except Exception as exc:  # any parser error becomes one clear message
        raise MeshError(source, f"unreadable: {type(exc).__name__}: {exc}".strip()) from None
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise MeshError(source, "no triangle geometry in the file")
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(source, f"not a triangle mesh ({type(loaded).__name__})")
    return validate_mesh(loaded, source)


def save_mesh(mesh: trimesh.Trimesh, path: str | Path) -> Path:
    """Export atomically (temp file in the same folder, then rename); format from the suffix."""
    path = Path(path)
    with atomic_path(path, path.suffix) as tmp:
        mesh.export(tmp, file_type=path.suffix.lstrip(".").lower())
    return path


def collapsed_faces(faces: np.ndarray) -> np.ndarray:
    """(F,) bool: the faces (F, 3) that name one vertex twice — after a vertex merge, a segment with no
    area (marching cubes makes them where the field equals the level on a grid point)."""
    f = np.asarray(faces)
    return (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])


def drop_collapsed_faces(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh without its `collapsed_faces` (in place; returns it): the same surface, and an edge count
    and component count that see it as it is."""
    collapsed = collapsed_faces(mesh.faces)
    if collapsed.any():
        mesh.update_faces(~collapsed)
    return mesh
