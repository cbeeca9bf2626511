"""Headless pictures of meshes: grids and side-by-side pairs, via pyvista off-screen.

Every cell shows one mesh centred and scaled to fit its cell, seen from a fixed
3/4 view (from +x, +y, +z, looking at the origin, y up), light gray with smooth
shading on a white background. Images are (H, W, 3) uint8 arrays; PNGs are
written atomically (`spodify.io.atomic_path`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh

from spodify.io import atomic_path

__all__ = ["render_meshes", "render_pairs", "view_direction"]

#: unit vector from the look-at point towards the camera (3/4 view, slightly above)
view_direction: tuple[float, float, float] = tuple(
    (np.array([1.0, 0.75, 1.35]) / np.linalg.norm([1.0, 0.75, 1.35])).tolist()
)
_VIEW_ANGLE_DEG = 30.0
_SURFACE = (0.78, 0.78, 0.80)


def _normalised_vertices(mesh: trimesh.Trimesh) -> np.ndarray:
    """Vertices (V, 3) centred on the bbox centre, inside the unit ball."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    v = v - 0.5 * (v.min(0) + v.max(0))
    r = float(np.linalg.norm(v, axis=1).max())
    return v / r if r > 0 else v


def _fit_camera(vertices: np.ndarray | None, margin: float = 1.2) -> tuple[np.ndarray, np.ndarray]:
    """Focal point and camera position (each (3,)) that frame ``vertices`` (V, 3) tightly.

    The camera looks along ``-view_direction`` with y up and a perspective view
    angle of ``_VIEW_ANGLE_DEG``; the projected points are centred in the view.
    """
    back = np.asarray(view_direction)
    if vertices is None or len(vertices) == 0:
        return np.zeros(3), back * 4.0
    right = np.cross(-back, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, -back)
    a, b, c = vertices @ right, vertices @ up, vertices @ back
    centre = 0.5 * (a.max() + a.min()) * right + 0.5 * (b.max() + b.min()) * up
    a, b = a - 0.5 * (a.max() + a.min()), b - 0.5 * (b.max() + b.min())
    t = math.tan(math.radians(0.5 * _VIEW_ANGLE_DEG)) / margin
    dist = float(np.max(np.maximum(np.abs(a), np.abs(b)) / t + c))
    return centre, centre + max(dist, 1e-3) * back


def _is_empty(mesh: trimesh.Trimesh | None) -> bool:
    return mesh is None or len(mesh.faces) == 0 or len(mesh.vertices) == 0


def _polydata(mesh: trimesh.Trimesh):  # -> pyvista.PolyData
    import pyvista as pv

    f = np.asarray(mesh.faces, dtype=np.int64)
    cells = np.hstack([np.full((len(f), 1), 3, dtype=np.int64), f]).ravel()
    return pv.PolyData(_normalised_vertices(mesh), cells)


def _import_pyvista():
    try:
        import pyvista as pv
    except Exception as e:  # pragma: no cover - depends on the machine
        raise RuntimeError(f"spodify.viz.render needs pyvista/VTK for headless rendering: {e}") from e
    return pv


def _title_font_size(title: str, font_size: int, cell_px: int) -> int:
    """Largest font size <= ``font_size`` at which ``title`` fits a ``cell_px`` wide cell."""
    return max(5, min(font_size, int(0.9 * cell_px / (1.15 * max(len(title), 1)))))


def _draw_cell(
    plotter, mesh: trimesh.Trimesh | None, title: str | None, font_size: int, cell_px: int
) -> None:
    """Draw one mesh (or an 'empty' label) into the active subplot."""
    plotter.set_background("white")
    if _is_empty(mesh):
        plotter.add_text("empty", position="lower_edge", font_size=font_size, color="gray")
    else:
        plotter.add_mesh(
            _polydata(mesh),
            color=_SURFACE,
            smooth_shading=True,
            split_sharp_edges=True,
            feature_angle=40.0,
            show_edges=False,
            ambient=0.25,
            diffuse=0.75,
            specular=0.15,
        )
    if title:
        size = _title_font_size(str(title), font_size, cell_px)
        plotter.add_text(str(title), position="upper_edge", font_size=size, color="black")
    focal, position = _fit_camera(None if _is_empty(mesh) else _normalised_vertices(mesh))
    cam = plotter.camera
    cam.focal_point = tuple(focal)
    cam.position = tuple(position)
    cam.up = (0.0, 1.0, 0.0)
    cam.view_angle = _VIEW_ANGLE_DEG
    plotter.renderer.reset_camera_clipping_range()


def _write_png_atomic(image: np.ndarray, path: str | Path) -> None:
    """Write an (H, W, 3) uint8 image as PNG (`spodify.io.atomic_path`)."""
    from PIL import Image

    with atomic_path(path, ".png") as tmp:
        Image.fromarray(image).save(tmp, format="PNG")


def render_meshes(
    meshes: Sequence[trimesh.Trimesh | None],
    path: str | Path | None,
    ncols: int = 4,
    titles: Sequence[str] | None = None,
    image_size: int = 256,
) -> np.ndarray:
    """Render meshes in a grid of ``ncols`` columns, each cell ``image_size`` px square.

    ``None`` or empty meshes give an empty cell labelled "empty". Returns the
    image as an (rows * image_size, ncols * image_size, 3) uint8 array and, if
    ``path`` is given, writes it there as PNG. Raises RuntimeError if pyvista
    cannot render off-screen on this machine.
    """
    meshes = list(meshes)
    if titles is not None and len(titles) != len(meshes):
        raise ValueError(f"got {len(titles)} titles for {len(meshes)} meshes")
    n = max(len(meshes), 1)
    ncols = max(1, min(int(ncols), n))
    rows = math.ceil(n / ncols)
    pv = _import_pyvista()
    font_size = max(6, int(round(image_size / 28)))
    try:
        plotter = pv.Plotter(
            off_screen=True,
            shape=(rows, ncols),
            window_size=(ncols * image_size, rows * image_size),
            border=False,
            lighting="light_kit",
        )
    except Exception as e:
        raise RuntimeError(f"pyvista could not open an off-screen render window: {e}") from e
    try:
        for k in range(rows * ncols):
            plotter.subplot(k // ncols, k % ncols)
            mesh = meshes[k] if k < len(meshes) else None
            if k >= len(meshes):
                plotter.set_background("white")
                continue
            _draw_cell(plotter, mesh, titles[k] if titles is not None else None, font_size, image_size)
        image = plotter.screenshot(return_img=True)
    except Exception as e:
        raise RuntimeError(f"pyvista off-screen rendering failed: {e}") from e
    finally:
        plotter.close()
    if image is None:
        raise RuntimeError("pyvista off-screen rendering returned no image")
    image = np.ascontiguousarray(np.asarray(image)[..., :3], dtype=np.uint8)
    if path is not None:
        _write_png_atomic(image, path)
    return image


def render_pairs(
    pairs: Sequence[tuple[trimesh.Trimesh | None, trimesh.Trimesh | None]],
    path: str | Path | None,
    titles: Sequence[str] | None = None,
    image_size: int = 256,
) -> np.ndarray:
    """Render (left, right) pairs side by side, one pair per row (e.g. generated vs nearest).

    ``titles``: one per pair (shown over the left cell) or one per mesh
    (``2 * len(pairs)``). Returns an (len(pairs) * image_size, 2 * image_size, 3) uint8 image.
    """
    flat: list[trimesh.Trimesh | None] = [m for pair in pairs for m in pair]
    cell_titles: list[str] | None = None
    if titles is not None:
        titles = list(titles)
        if len(titles) == len(pairs):
            cell_titles = [s for t in titles for s in (t, "")]
        elif len(titles) == len(flat):
            cell_titles = titles
        else:
            raise ValueError(f"got {len(titles)} titles for {len(pairs)} pairs")
    return render_meshes(flat, path, ncols=2, titles=cell_titles, image_size=image_size)
