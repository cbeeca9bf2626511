"""generate.py mode=reconstruct's measures: PointFlow Chamfer (squared) and volumetric IoU, known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from spodify.metrics.chamfer import chamfer_distance
from spodify.pipeline.reconstruct import _summary, compare_meshes


def test_reconstruction_chamfer_is_squared_distances_both_ways():
    """compare_meshes measures with spodify.metrics' Chamfer (one definition); known answers for it."""
    g = np.stack(np.meshgrid(*(np.arange(5.0),) * 3, indexing="ij"), -1).reshape(-1, 3)  # spacing 1
    shifted = g + np.array([0.1, 0.0, 0.0])
    assert chamfer_distance(g, shifted) == pytest.approx(2 * 0.1**2, rel=1e-9)  # not 2 · 0.1
    assert chamfer_distance(g, g) == 0.0
    one_extra = np.vstack([g, [[0.0, 0.0, 4.0 + 10.0]]])  # a far point counts in one direction only
    assert chamfer_distance(g, one_extra) == pytest.approx(10.0**2 / len(one_extra))


def test_compare_meshes_chamfer_equals_a_kd_tree_by_hand():
    """The reconstruction Chamfer on 20 000 surface samples is the cKDTree formula it replaced, to float rounding."""
    a = trimesh.creation.box(extents=(0.6, 0.4, 0.3))
    b = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    got = compare_meshes(a, b, 1.2, n_points=20000, iou_points=1000, seed=3)["chamfer"]
    rng = np.random.default_rng(3)  # compare_meshes' draws, in its order
    pa = trimesh.sample.sample_surface(a, 20000, seed=rng)[0] * 1.2
    pb = trimesh.sample.sample_surface(b, 20000, seed=rng)[0] * 1.2
    da, db = cKDTree(pb).query(pa)[0], cKDTree(pa).query(pb)[0]
    assert got == pytest.approx(float(np.mean(da**2) + np.mean(db**2)), rel=1e-12)


def test_compare_meshes_known_iou_and_unit_scale():
    a = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    b = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    b.apply_translation((0.05, 0.0, 0.0))
    r1 = compare_meshes(a, b, 1.0, n_points=4000, iou_points=40000)
    assert r1["iou"] == pytest.approx(0.45 / 0.55, abs=0.01)  # overlap 0.45 of a 0.55 union along x
    r2 = compare_meshes(a, b, 2.0, n_points=4000, iou_points=40000)
    assert r2["chamfer"] == pytest.approx(4.0 * r1["chamfer"], rel=1e-9)  # distances scale by 2, squared
    same = compare_meshes(a, a.copy(), 1.0, n_points=4000)
    assert same["iou"] == 1.0 and same["chamfer"] < 0.25 * r1["chamfer"]
    empty = compare_meshes(a, None, 1.0)
    assert empty["empty"] and empty["iou"] == 0.0 and np.isnan(empty["chamfer"])


def test_summary_counts_failures_and_empties():
    rows = [{"chamfer": 1.0, "iou": 0.5, "empty": False}, {"chamfer": 3.0, "iou": 0.7, "empty": False},
            {"chamfer": float("nan"), "iou": 0.0, "empty": True}, {"error": "open sheet"}]
    s = _summary(rows)
    assert s == {"count": 4, "reconstructed": 2, "failed": 2, "mean_chamfer": 2.0, "median_chamfer": 2.0, "mean_iou": pytest.approx(0.6)}
