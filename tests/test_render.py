"""Tests of headless mesh rendering."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import trimesh

from spodify.viz.render import render_meshes, render_pairs

SIZE = 128


def _nonwhite(img: np.ndarray) -> np.ndarray:
    return (img < 245).any(axis=-1)


def _cell(img: np.ndarray, r: int, c: int, size: int = SIZE) -> np.ndarray:
    return img[r * size : (r + 1) * size, c * size : (c + 1) * size]


def _check_object_cell(cell: np.ndarray) -> None:
    s = cell.shape[0]
    centre = _nonwhite(cell[3 * s // 8 : 5 * s // 8, 3 * s // 8 : 5 * s // 8])
    assert centre.mean() > 0.9
    k = s // 10
    for corner in (cell[:k, :k], cell[:k, -k:], cell[-k:, :k], cell[-k:, -k:]):
        assert not _nonwhite(corner).any()


def test_sphere_grid_png(tmp_path: Path) -> None:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=5.0)  # scale must not matter
    path = tmp_path / "grid.png"
    img = render_meshes([sphere, sphere.copy()], path, ncols=2, image_size=SIZE)
    assert img.shape == (SIZE, 2 * SIZE, 3) and img.dtype == np.uint8
    for c in range(2):
        _check_object_cell(_cell(img, 0, c))
    assert path.exists() and not (tmp_path / "grid.png.tmp").exists()
    loaded = matplotlib.image.imread(path)
    assert loaded.shape[:2] == (SIZE, 2 * SIZE)


def test_none_and_empty_entries(tmp_path: Path) -> None:
    box = trimesh.creation.box()
    meshes = [None, box, trimesh.Trimesh(), None, box]
    img = render_meshes(meshes, tmp_path / "x.png", ncols=3, titles=list("abcde"), image_size=SIZE)
    assert img.shape == (2 * SIZE, 3 * SIZE, 3)
    _check_object_cell(_cell(img, 0, 1))
    # empty cell: no object in the middle, but a small label somewhere
    empty = _cell(img, 0, 0)
    assert not _nonwhite(empty[3 * SIZE // 8 : 5 * SIZE // 8, 3 * SIZE // 8 : 5 * SIZE // 8]).any()
    assert _nonwhite(empty).any()
    # the padding cell after the last mesh is blank
    assert not _nonwhite(_cell(img, 1, 2)).any()


def test_no_path_returns_image() -> None:
    img = render_meshes([trimesh.creation.icosphere(2)], None, image_size=SIZE)
    assert img.shape == (SIZE, SIZE, 3)


def test_render_pairs(tmp_path: Path) -> None:
    a, b = trimesh.creation.icosphere(2), trimesh.creation.box()
    path = tmp_path / "pairs.png"
    img = render_pairs([(a, b), (b, a), (a, None)], path, titles=["p0", "p1", "p2"])
    assert img.shape == (3 * 256, 2 * 256, 3)
    _check_object_cell(_cell(img, 1, 1, 256))
    assert matplotlib.image.imread(path).shape[:2] == (3 * 256, 2 * 256)


def test_title_count_mismatch() -> None:
    with pytest.raises(ValueError):
        render_meshes([None, None], None, titles=["only one"])
