"""The exact nearest-neighbour Chamfer engine (kdtree) against brute force and the torch path."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.distance import cdist

import spodify.metrics.nn_kernels as nn_kernels
from spodify.metrics import cloud_index, generation_metrics, novelty, pairwise_chamfer, sample_surface
from spodify.metrics.chamfer import _tile_size, _tiles, nearest_chamfer
from spodify.metrics.nn_kernels import leaf_starts

torch.set_num_threads(1)


def cd_ref(a: np.ndarray, b: np.ndarray) -> float:
    """PointFlow's CD by brute force in float64."""
    d = cdist(np.asarray(a, np.float64), np.asarray(b, np.float64), "sqeuclidean")
    return float(d.min(axis=1).mean() + d.min(axis=0).mean())


def nn_ref(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = cdist(np.asarray(a, np.float64), np.asarray(b, np.float64), "sqeuclidean")
    return d.min(axis=1), d.min(axis=0)


@pytest.fixture(scope="module")
def surface_clouds() -> np.ndarray:
    """Six 2048-point clouds of different, rotated shapes inside the unit cube."""
    rng = np.random.default_rng(3)
    meshes = [trimesh.creation.box(extents=(0.9, 0.5, 0.3)), trimesh.creation.icosphere(3, radius=0.45),
              trimesh.creation.cylinder(radius=0.3, height=0.8), trimesh.creation.capsule(radius=0.2, height=0.5),
              trimesh.creation.box(extents=(0.2, 0.9, 0.9)), trimesh.creation.annulus(0.2, 0.45, 0.3)]
    out = []
    for k, m in enumerate(meshes):
        m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
        out.append(sample_surface(m, 2048, seed=k))
    return np.stack(out)


def test_leaf_layout_is_balanced_and_covers_every_point():
    for p, leaf in [(2048, 16), (257, 16), (16, 16), (17, 16), (1, 16), (1000, 7)]:
        s = leaf_starts(p, leaf)
        sizes = np.diff(s)
        assert s[0] == 0 and s[-1] == p and sizes.max() <= leaf and sizes.min() >= 1
        assert len(sizes) & (len(sizes) - 1) == 0  # a power of two: a complete binary tree
        assert sizes.max() - sizes.min() <= 1
    with pytest.raises(ValueError):
        leaf_starts(0, 16)


def test_index_keeps_the_points_and_boxes_bound_them(surface_clouds):
    ix = cloud_index(surface_clouds)
    L = len(ix.starts) - 1
    for n in range(len(ix)):
        # the same points, reordered
        a = np.sort(surface_clouds[n].view([("", np.float32)] * 3).ravel())
        b = np.sort(np.ascontiguousarray(ix.pts[n].T).view([("", np.float32)] * 3).ravel())
        assert np.array_equal(a, b)
        for leaf in range(L):
            p = ix.pts[n][:, ix.starts[leaf]:ix.starts[leaf + 1]]
            np.testing.assert_array_equal(ix.nodes[n, :3, L + leaf], p.min(axis=1))
            np.testing.assert_array_equal(ix.nodes[n, 3:, L + leaf], p.max(axis=1))
        for k in range(1, L):  # every parent box holds its children's boxes
            assert np.all(ix.nodes[n, :3, k] <= ix.nodes[n, :3, 2 * k]) and np.all(ix.nodes[n, 3:, k] >= ix.nodes[n, 3:, 2 * k + 1])
    assert ix.pts.dtype == ix.nodes.dtype == np.float32
    assert cloud_index(surface_clouds.astype(np.float64)).nodes.dtype == np.float64
    assert cloud_index(ix) is ix


def _pair_minima(ix, i, j):
    L = len(ix.starts) - 1
    ba, bb = np.empty(16 * L, ix.pts.dtype), np.empty(16 * L, ix.pts.dtype)
    gap, cand = np.empty(L, ix.pts.dtype), np.empty(L, np.int64)
    cd, evals = nn_kernels.pair_chamfer(ix.pts[i], ix.nodes[i], ix.starts, ix.pts[j], ix.nodes[j], ix.starts,
                                        ba, bb, gap, cand)
    return cd, evals, ba, bb


def test_nearest_neighbours_are_the_true_ones(surface_clouds):
    """Per point, the engine's minimum is the brute-force minimum computed with the same
    arithmetic, bit for bit: float64 for float64 clouds, float32 for float32 clouds
    (within 3e-7 relative of the float64 truth: five roundings of 2^-24)."""
    for dtype in (np.float64, np.float32):
        ix = cloud_index(surface_clouds.astype(dtype))
        for i, j in [(0, 1), (1, 0), (2, 5), (3, 3), (4, 2)]:
            cd, evals, ba, bb = _pair_minima(ix, i, j)  # 2048 = 128 full leaves: no padding slots
            a, b = ix.pts[i].T, ix.pts[j].T
            diff = a[:, None, :] - b[None, :, :]  # in the clouds' dtype
            d = (diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]) + diff[..., 2] * diff[..., 2]
            np.testing.assert_array_equal(ba, d.min(axis=1))
            np.testing.assert_array_equal(bb, d.min(axis=0))
            ra, rb = nn_ref(a, b)  # float64 truth
            np.testing.assert_allclose(ba, ra, rtol=3e-7, atol=0)
            np.testing.assert_allclose(bb, rb, rtol=3e-7, atol=0)
            assert cd == pytest.approx(ra.mean() + rb.mean(), rel=1e-15 if dtype == np.float64 else 3e-7)
            assert evals < 2048 * 2048 / 2  # it did prune (both directions brute force: 8.4M)


def test_minima_are_brute_force_for_unequal_leaf_counts():
    """Clouds of different sizes (1 to 128 leaves; one or two 64-leaf candidate words, a
    tree of B shallower or deeper than A's): the per-point minima of both directions equal
    float32 brute force bit for bit."""
    rng = np.random.default_rng(11)
    sizes = [1, 5, 16, 17, 100, 1000, 1500, 2048]
    clouds = [(rng.random((p, 3)) - 0.5).astype(np.float32) for p in sizes]
    for a, b in [(0, 7), (7, 0), (1, 4), (4, 6), (6, 4), (2, 3), (5, 7), (7, 5), (7, 7)]:
        ia, ib = cloud_index(clouds[a][None]), cloud_index(clouds[b][None])
        LA, LB = len(ia.starts) - 1, len(ib.starts) - 1
        ba, bb = np.empty(16 * LA, np.float32), np.empty(16 * LB, np.float32)
        gap, cand = np.empty(max(LA, LB), np.float32), np.empty(max(LA, LB), np.int64)
        nn_kernels.pair_chamfer(ia.pts[0], ia.nodes[0], ia.starts, ib.pts[0], ib.nodes[0], ib.starts, ba, bb, gap, cand)
        A, B = ia.pts[0].T, ib.pts[0].T  # slots, padding included (it repeats real points)
        diff = A[:, None, :] - B[None, :, :]
        d = (diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]) + diff[..., 2] * diff[..., 2]
        np.testing.assert_array_equal(ba, d.min(axis=1))
        np.testing.assert_array_equal(bb, d.min(axis=0))


def test_kdtree_matches_float64_brute_force_on_random_clouds():
    rng = np.random.default_rng(0)
    X = (rng.random((5, 300, 3)) - 0.5).astype(np.float32)
    Y = (rng.random((4, 257, 3)) - 0.5).astype(np.float32)  # P != Q, not powers of two
    ref = np.array([[cd_ref(a, b) for b in Y] for a in X])
    got = pairwise_chamfer(X, Y, engine="kdtree", progress=False)
    assert got.shape == (5, 4) and got.dtype == np.float64
    np.testing.assert_allclose(got, ref, rtol=1e-6)  # float32 distances, float64 sums
    np.testing.assert_allclose(pairwise_chamfer(X.astype(np.float64), Y, engine="kdtree", progress=False), ref, rtol=1e-12)
    # tiny clouds, one point, duplicates, a far-away cloud
    A = np.zeros((1, 1, 3))
    B = np.array([[[3.0, 4.0, 0.0], [3.0, 4.0, 0.0], [6.0, 8.0, 0.0]]])
    assert pairwise_chamfer(A, B, engine="kdtree", progress=False)[0, 0] == pytest.approx(25.0 + (25 + 25 + 100) / 3)
    far = X[:2] + np.float32(100.0)
    np.testing.assert_allclose(pairwise_chamfer(X[:2], far, engine="kdtree", progress=False),
                               [[cd_ref(a, b) for b in far] for a in X[:2]], rtol=1e-6)


def test_kdtree_and_torch_agree_to_float_rounding(surface_clouds):
    X, Y = surface_clouds[:3], surface_clouds[3:]
    kd = pairwise_chamfer(X, Y, engine="kdtree", progress=False)
    t64 = pairwise_chamfer(X, Y, engine="torch", device="cpu", dtype=torch.float64, progress=False)
    t32 = pairwise_chamfer(X, Y, engine="torch", device="cpu", progress=False)
    np.testing.assert_allclose(kd, t64, rtol=1e-6)
    np.testing.assert_allclose(kd, t32, rtol=1e-4)  # float32 expansion |a|^2 + |b|^2 - 2ab
    S = pairwise_chamfer(surface_clouds, engine="kdtree", progress=False)
    assert np.array_equal(S, S.T) and np.all(np.diag(S) == 0)
    np.testing.assert_allclose(S, pairwise_chamfer(surface_clouds, engine="torch", device="cpu",
                                                   dtype=torch.float64, progress=False), rtol=1e-6)
    S64 = pairwise_chamfer(surface_clouds.astype(np.float64), engine="kdtree", progress=False)
    np.testing.assert_allclose(S64, pairwise_chamfer(surface_clouds, engine="torch", device="cpu",
                                                     dtype=torch.float64, progress=False), rtol=1e-12)
    # identical clouds (a permuted copy) are at distance exactly 0
    perm = surface_clouds[:, np.random.default_rng(1).permutation(2048)]
    assert np.all(np.diag(pairwise_chamfer(surface_clouds, perm, engine="kdtree", progress=False)) == 0.0)


def test_tiles_cover_the_matrix_once_and_balance_small_matrices():
    for n, m, sym in [(40, 40, False), (70, 40, False), (70, 70, True), (500, 500, True), (3, 1, False), (2, 2, True)]:
        tiles = _tiles(n, m, sym, _tile_size(n, m, sym))
        seen = np.zeros((n, m), int)
        for _, _, ii, jj in tiles:
            seen[ii, jj] += 1
        want = np.triu(np.ones((n, m), int), 1) if sym else np.ones((n, m), int)
        assert np.array_equal(seen, want)
    assert _tile_size(500, 500, False) == 32 and len(_tiles(40, 40, False, _tile_size(40, 40, False))) == 16


def test_threads_tiles_and_index_slices_give_the_same_matrix():
    rng = np.random.default_rng(5)
    X = (rng.random((70, 64, 3)) - 0.5).astype(np.float32)  # 70 clouds: several 32-cloud tiles
    one = pairwise_chamfer(X, engine="kdtree", threads=1, progress=False)
    two = pairwise_chamfer(X, engine="kdtree", threads=2, progress=False)
    assert np.array_equal(one, two)
    ix = cloud_index(X, threads=1)
    ix2 = cloud_index(X, threads=2)  # two chunks of clouds built by two threads
    assert np.array_equal(ix.pts, ix2.pts) and np.array_equal(ix.nodes, ix2.nodes)
    np.testing.assert_array_equal(pairwise_chamfer(ix[:33], ix[33:], progress=False), one[:33, 33:])
    np.testing.assert_array_equal(pairwise_chamfer(ix[np.array([5, 2])], ix[:3], progress=False), one[[5, 2]][:, :3])
    with pytest.raises(ValueError, match="torch engine"):
        pairwise_chamfer(ix, engine="torch")
    with pytest.raises(ValueError, match="unknown Chamfer engine"):
        pairwise_chamfer(X, engine="grid")


def test_kdtree_resumes_from_tiles_and_caches_the_matrix(tmp_path, monkeypatch):
    rng = np.random.default_rng(6)
    X = (rng.random((70, 48, 3)) - 0.5).astype(np.float32)
    Y = (rng.random((40, 48, 3)) - 0.5).astype(np.float32)
    assert len(_tiles(70, 40, False, _tile_size(70, 40, False))) == 15
    ref = pairwise_chamfer(X, Y, engine="kdtree", progress=False)
    real = nn_kernels.chamfer_pairs
    calls = []

    def flaky(*a):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt  # killed during the 4th of 15 tiles (14 x 14 clouds)
        return real(*a)

    monkeypatch.setattr(nn_kernels, "chamfer_pairs", flaky)
    with pytest.raises(KeyboardInterrupt):
        pairwise_chamfer(X, Y, resume_dir=tmp_path, threads=1, progress=False)
    assert len(list(tmp_path.glob("*.parts/*.npy"))) == 3
    calls.clear()
    monkeypatch.setattr(nn_kernels, "chamfer_pairs", lambda *a: (calls.append(1), real(*a))[1])
    D = pairwise_chamfer(X, Y, resume_dir=tmp_path, threads=2, progress=False)
    assert len(calls) == 12 and np.array_equal(D, ref)  # only the twelve missing tiles
    assert not list(tmp_path.glob("*.parts")) and len(list(tmp_path.glob("*.npy"))) == 1
    # finished: no computation at all; other clouds: another matrix
    monkeypatch.setattr(nn_kernels, "chamfer_pairs", lambda *a: 1 / 0)
    assert np.array_equal(pairwise_chamfer(X, Y, resume_dir=tmp_path, progress=False), ref)
    with pytest.raises(ZeroDivisionError):
        pairwise_chamfer(X, Y[::-1], resume_dir=tmp_path, progress=False)


def test_metrics_and_novelty_equal_on_both_engines(surface_clouds):
    S, R = surface_clouds[:3], surface_clouds[3:]
    kd = generation_metrics(S, R, engine="kdtree", progress=False, return_matrices=True)
    tc = generation_metrics(S, R, engine="torch", device="cpu", dtype=torch.float64, progress=False, return_matrices=True)
    for key in ("d_sr", "d_ss", "d_rr"):
        np.testing.assert_allclose(kd[key], tc[key], rtol=1e-6)
    for key in ("mmd_cd", "cov_cd", "nna_cd"):
        assert kd[key] == pytest.approx(tc[key], rel=1e-6)
    nov = novelty(S, surface_clouds[::-1], engine="kdtree", progress=False)
    assert np.array_equal(nov["indices"], [5, 4, 3]) and np.all(nov["distances"] == 0.0)


def test_bounded_pair_stops_above_the_limit_and_is_exact_below(surface_clouds):
    ix = cloud_index(surface_clouds)
    L = len(ix.starts) - 1
    scratch = lambda: (np.empty(16 * L, np.float32), np.empty(16 * L, np.float32), np.empty(L, np.float32),
                       np.empty(L, np.int64))
    for i, j in [(0, 1), (2, 5), (3, 3)]:
        args = (ix.pts[i], ix.nodes[i], ix.starts, ix.pts[j], ix.nodes[j], ix.starts)
        cd, full = nn_kernels.pair_chamfer(*args, *scratch())
        assert cd == pairwise_chamfer(ix[np.array([i])], ix[np.array([j])], progress=False)[0, 0]
        assert nn_kernels.pair_chamfer(*args, *scratch(), cd)[0] == cd  # equal to the limit: computed in full
        assert nn_kernels.pair_chamfer(*args, *scratch(), np.nextafter(cd, 1.0))[0] == cd
        if cd > 0:
            low, part = nn_kernels.pair_chamfer(*args, *scratch(), 0.25 * cd)
            assert low == np.inf and part < full  # stopped, after fewer distances


def test_nearest_chamfer_is_the_argmin_of_the_matrix():
    rng = np.random.default_rng(12)
    X = (rng.random((11, 200, 3)) - 0.5).astype(np.float32)
    Y = (rng.random((23, 200, 3)) - 0.5).astype(np.float32) * rng.uniform(0.3, 1.5, (23, 1, 3)).astype(np.float32)
    Y[7] = X[2]  # an exact copy: distance 0
    Y[15] = X[4][::-1]  # the same points in another order, and its duplicate at a higher index
    Y[19] = Y[15]
    D = pairwise_chamfer(X, Y, engine="kdtree", progress=False)
    for threads in (1, 2):
        d, i = nearest_chamfer(X, Y, threads=threads, progress=False)
        assert np.array_equal(i, D.argmin(axis=1)) and np.array_equal(d, D.min(axis=1))
    assert i[2] == 7 and d[2] == 0.0 and i[4] == 15 and d[4] == 0.0  # the lowest index of a tie
    nov = novelty(X, Y, progress=False)  # kdtree engine on CPU: the search
    assert np.array_equal(nov["indices"], D.argmin(axis=1)) and np.array_equal(nov["distances"], D.min(axis=1))
    tc = novelty(X, Y, engine="torch", device="cpu", dtype=torch.float64, progress=False)
    assert np.array_equal(tc["indices"], D.argmin(axis=1))
    np.testing.assert_allclose(tc["distances"], D.min(axis=1), rtol=1e-6)


def test_nearest_chamfer_resumes_from_chunks(tmp_path, monkeypatch):
    rng = np.random.default_rng(13)
    X = (rng.random((20, 64, 3)) - 0.5).astype(np.float32)  # chunks of 8 rows: 8, 8, 4
    Y = (rng.random((9, 64, 3)) - 0.5).astype(np.float32)
    ref = nearest_chamfer(X, Y, progress=False)
    real = nn_kernels.nearest_bounded
    calls = []

    def flaky(*a):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a)

    monkeypatch.setattr(nn_kernels, "nearest_bounded", flaky)
    with pytest.raises(KeyboardInterrupt):
        nearest_chamfer(X, Y, threads=1, resume_dir=tmp_path, progress=False)
    saved = len(list(tmp_path.glob("*.nearest/0*.npy")))
    assert 1 <= saved <= 2 and not list(tmp_path.glob("*.nearest/all.npy"))  # the failed chunk is missing
    calls.clear()
    monkeypatch.setattr(nn_kernels, "nearest_bounded", lambda *a: (calls.append(1), real(*a))[1])
    d, i = nearest_chamfer(X, Y, threads=2, resume_dir=tmp_path, progress=False)
    assert len(calls) == 3 - saved and np.array_equal(d, ref[0]) and np.array_equal(i, ref[1])
    monkeypatch.setattr(nn_kernels, "nearest_bounded", lambda *a: 1 / 0)  # finished: read back
    d, i = nearest_chamfer(X, Y, resume_dir=tmp_path, progress=False)
    assert np.array_equal(d, ref[0]) and np.array_equal(i, ref[1]) and i.dtype == np.int64
