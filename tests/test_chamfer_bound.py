"""The grid lower bound of the Chamfer distance and the searches that prune with it,
against the full matrices (exact equality) and float64 brute force."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import spodify.metrics.nn_kernels as nn_kernels
from spodify.data.procedural import generate_shape
from spodify.metrics import generation_metrics, novelty, pairwise_chamfer, sample_surface
from spodify.metrics.chamfer import chamfer_lower_bound, cloud_grid, nearest_chamfer

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def chairs() -> np.ndarray:
    """40 procedural chairs, 2048 points each (unit-cube frame)."""
    return np.stack([sample_surface(generate_shape("chairs", i), 2048, seed=i) for i in range(40)])


def adversarial_clouds(rng: np.random.Generator, n: int, p: int) -> list[np.ndarray]:
    """Clouds that probe the bound's edge cases: inside the cube, partly or wholly outside
    it, far away, on cell edges and a rounding step either side of them, squashed into one
    cell, of different sizes."""
    edges = -0.5 + np.arange(17) / 16.0
    out = []
    for k in range(n):
        kind = k % 7
        q = p if k % 3 else p // 2 + 1  # unequal point counts
        if kind == 0:
            x = rng.random((q, 3)) - 0.5
        elif kind == 1:  # partly outside the cube
            x = (rng.random((q, 3)) - 0.5) * rng.uniform(1.0, 1.6) + rng.normal(0, 0.2, 3)
        elif kind == 2:  # far outside
            x = rng.normal(0, 0.05, (q, 3)) + rng.choice([-1, 1], 3) * rng.uniform(0.6, 5.0, 3)
        elif kind == 3:  # on cell edges and one float step either side
            x = rng.choice(edges, (q, 3))
            x = np.where(rng.random((q, 3)) < 0.3, np.nextafter(x, -np.inf), x)
            x = np.where(rng.random((q, 3)) < 0.3, np.nextafter(x, np.inf), x)
        elif kind == 4:  # one cell
            x = rng.uniform(0.0, 1 / 16, (q, 3)) + 0.125
        elif kind == 5:  # a thin surface near a face of the cube, tiny offsets around 0
            x = rng.random((q, 3)) - 0.5
            x[:, 0] = rng.choice([0.5, -0.5, 1e-30, -1e-30, -2.0**-60], q)
        else:  # a stretched blob
            x = rng.normal(0, 1, (q, 3)) * rng.uniform(0.02, 0.4, 3)
        out.append(x)
    return out


def cd64(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.spatial.distance import cdist

    d = cdist(a.astype(np.float64), b.astype(np.float64), "sqeuclidean")
    return float(d.min(axis=1).mean() + d.min(axis=0).mean())


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_bound_is_below_the_exact_distance_for_thousands_of_pairs(dtype):
    """70 x 70 = 4900 pairs of adversarial clouds (and their float32 / float64 forms): the
    bound never exceeds the float64 brute-force CD, and with the search's margin never
    exceeds the engine's computed CD, at 16^3 and at 8^3 / 32^3 cells."""
    rng = np.random.default_rng(21)
    clouds = adversarial_clouds(rng, 70, 96)
    by_size: dict[int, list[int]] = {}
    for k, c in enumerate(clouds):
        by_size.setdefault(len(c), []).append(k)
    groups = [np.array([clouds[k] for k in ks], dtype=dtype) for ks in by_size.values()]
    order = [k for ks in by_size.values() for k in ks]
    exact = np.array([[cd64(clouds[a], clouds[b]) for b in order] for a in order])
    engine = np.block([[pairwise_chamfer(x, y, engine="kdtree", progress=False) for y in groups] for x in groups])
    for G in (16, 8, 32):
        lb = np.block([[chamfer_lower_bound(x, y, G=G) for y in groups] for x in groups])
        assert lb.shape == (70, 70) and np.all(lb >= 0)
        assert np.all(lb <= exact * (1 + 1e-12)), float(np.max(lb / np.maximum(exact, 1e-300)))
        assert np.all(lb * nn_kernels_keep() <= engine)
        assert np.mean(lb > 0.25 * exact) > 0.3  # and it is not vacuous


def nn_kernels_keep() -> float:
    from spodify.metrics.chamfer import KEEP

    return KEEP


def test_bound_on_chairs_is_below_and_the_grid_is_consistent(chairs):
    X = chairs[:20]
    noisy = (chairs[20:] + np.random.default_rng(2).normal(0, 0.02, chairs[20:].shape)).astype(np.float32)
    lb = chamfer_lower_bound(X, noisy)
    D = pairwise_chamfer(X, noisy, engine="kdtree", progress=False)
    assert np.all(lb <= D * (1 + 1e-6)) and np.median(lb / D) > 0.2
    g = cloud_grid(X)
    assert np.array_equal(g.counts.sum(axis=1), np.full(20, 2048.0))
    for n in range(3):  # every occupied cell has ell = 0, every listed cell is occupied
        cells = g.cells[n, : g.ncell[n]]
        assert np.all(np.diff(cells) > 0) and np.all(g.ell[n, cells] == 0) and np.all(g.counts[n, : g.ncell[n]] > 0)
        assert np.count_nonzero(g.ell[n] == 0) == g.ncell[n]
    assert cloud_grid(X) is g  # cached by content
    assert np.array_equal(chamfer_lower_bound(g, g).diagonal(), np.zeros(20))


def test_cd_of_a_pair_is_the_same_float_both_ways(chairs):
    """The searches rely on CD(A, B) == CD(B, A) bit for bit (the matrix's S x S triangle
    holds the pair in one orientation only)."""
    X = chairs[:10]
    Y = (chairs[10:25] + np.random.default_rng(4).normal(0, 0.01, chairs[10:25].shape)).astype(np.float32)
    assert np.array_equal(pairwise_chamfer(X, Y, progress=False), pairwise_chamfer(Y, X, progress=False).T)


def _with_ties(chairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    X = chairs[:12].copy()
    Y = (chairs[12:] + rng.normal(0, 0.003, chairs[12:].shape)).astype(np.float32)
    Y[3] = X[5]  # an exact copy ...
    Y[17] = X[5][rng.permutation(2048)]  # ... and a permuted one at a higher index: a tie at 0
    Y[9] = Y[20]  # two equal candidates: a tie at a positive distance, lower index first
    X[7] = Y[20]
    Y[11] = X[2] + np.float32(1e-7)  # near-duplicates
    Y[1] = X[2] - np.float32(1e-7)
    return X, Y


def test_bounded_search_is_the_argmin_of_the_matrix(chairs):
    X, Y = _with_ties(chairs)
    D = pairwise_chamfer(X, Y, engine="kdtree", progress=False)
    for threads in (1, 2):
        d, i, st = nearest_chamfer(X, Y, threads=threads, progress=False, return_stats=True)
        assert np.array_equal(d, D.min(axis=1)) and np.array_equal(i, D.argmin(axis=1))
        assert st.computed + st.pruned == st.candidates == X.shape[0] * Y.shape[0] and st.pruned > 0
    assert i[5] == 3 and d[5] == 0.0 and i[7] == 9
    d0, i0, st0 = nearest_chamfer(X, Y, bound=False, progress=False, return_stats=True)  # the previous search
    assert np.array_equal(d0, d) and np.array_equal(i0, i) and st0.pruned == 0 and st0.computed == st0.candidates
    for G in (8, 32):
        dg, ig = nearest_chamfer(X, Y, grid=G, progress=False)
        assert np.array_equal(dg, d) and np.array_equal(ig, i)
    # leave-one-out within one set: the matrix with an infinite diagonal
    Z = np.concatenate([X, Y])
    DZ = pairwise_chamfer(Z, engine="kdtree", progress=False)
    np.fill_diagonal(DZ, np.inf)
    dz, iz, stz = nearest_chamfer(Z, Z, exclude_self=True, progress=False, return_stats=True)
    assert np.array_equal(dz, DZ.min(axis=1)) and np.array_equal(iz, DZ.argmin(axis=1))
    assert stz.candidates == len(Z) * (len(Z) - 1) == stz.computed + stz.pruned
    # one cloud without itself: no candidate
    d1, i1 = nearest_chamfer(X[:1], X[:1], exclude_self=True, progress=False)
    assert d1[0] == np.inf and i1[0] == -1
    with pytest.raises(ValueError, match="exclude_self"):
        nearest_chamfer(X, Y, exclude_self=True, progress=False)
    nov = novelty(X, Y, progress=False)
    assert np.array_equal(nov["indices"], D.argmin(axis=1)) and np.array_equal(nov["distances"], D.min(axis=1))


def test_bound_prunes_well_separated_clusters():
    """Queries near one of five far-apart centres: the bound must skip the other
    clusters' candidates without computing them (fails if the bound is 0 everywhere or
    pruning is off)."""
    rng = np.random.default_rng(9)
    centres = np.array([[-0.3, -0.3, -0.3], [0.3, 0.3, 0.3], [-0.3, 0.3, 0.0], [0.3, -0.3, 0.1], [0.0, 0.0, 0.4]])
    Y = np.stack([rng.normal(0, 0.04, (256, 3)) + centres[k % 5] for k in range(60)]).astype(np.float32)
    X = np.stack([rng.normal(0, 0.04, (256, 3)) + centres[k % 5] for k in range(10)]).astype(np.float32)
    D = pairwise_chamfer(X, Y, progress=False)
    d, i, st = nearest_chamfer(X, Y, progress=False, return_stats=True)
    assert np.array_equal(d, D.min(axis=1)) and np.array_equal(i, D.argmin(axis=1))
    assert st.computed <= 0.3 * X.shape[0] * Y.shape[0] and st.pruned >= 0.7 * st.candidates
    lb = chamfer_lower_bound(X, Y)
    other = np.arange(60)[None, :] % 5 != np.arange(10)[:, None] % 5
    assert np.all(lb[other] > 0.5 * D[other]) and np.all(lb <= D)


def _assert_same_metrics(a: dict, b: dict) -> None:
    for key in ("mmd_cd", "mmd_cd_raw", "cov_cd", "nna_cd", "nna_cd_acc_ref", "nna_cd_acc_sample", "jsd"):
        assert a[key] == b[key] or (np.isnan(a[key]) and np.isnan(b[key])), (key, a[key], b[key])


def test_generation_metrics_by_search_equal_the_matrices(chairs, tmp_path):
    """Random clouds, chairs, near-duplicates and exact duplicates within and across the
    sets (ties for COV and 1-NNA): every value equal, float32 and float64."""
    rng = np.random.default_rng(5)
    Sr = (rng.random((14, 300, 3)) - 0.5).astype(np.float32)
    Rr = ((rng.random((11, 300, 3)) - 0.5) * rng.uniform(0.5, 1.2, (11, 1, 3))).astype(np.float32)
    X, Y = _with_ties(chairs)
    S, R = Y[:15].copy(), np.concatenate([X, Y[15:]])
    S[4] = R[0]  # a sample equal to a reference: a 1-NNA tie at 0 (the reference wins)
    S[6] = S[2]  # two equal samples
    R[13] = R[1]  # two equal references
    for s, r in [(Sr, Rr), (S, R), (S[:1], R), (S, R[:1])]:
        mat = generation_metrics(s, r, method="matrix", progress=False)
        nn = generation_metrics(s, r, progress=False, return_stats=True)  # the default on CPU
        _assert_same_metrics(mat, nn)
        assert set(nn["cd_search"]) == {"r->s", "s->r", "s->s", "r->r"}
    m64 = generation_metrics(S, R, method="matrix", dtype=torch.float64, progress=False)
    n64 = generation_metrics(S, R, method="nn", dtype=torch.float64, progress=False)
    _assert_same_metrics(m64, n64)
    assert m64["mmd_cd"] != generation_metrics(S, R, method="matrix", progress=False)["mmd_cd"]  # float64 did apply
    with pytest.raises(ValueError, match="method"):
        generation_metrics(S, R, method="nn", return_matrices=True, progress=False)
    with pytest.raises(ValueError, match="unknown method"):
        generation_metrics(S, R, method="grid", progress=False)


def test_reference_search_is_computed_once_per_reference_set(chairs, tmp_path, monkeypatch):
    R, S1 = chairs[:15], chairs[15:27]
    S2 = (chairs[27:] + np.random.default_rng(3).normal(0, 0.01, chairs[27:].shape)).astype(np.float32)
    first = generation_metrics(S1, R, resume_dir=tmp_path, progress=False, return_stats=True)
    calls = []
    real = nn_kernels.nearest_bounded
    monkeypatch.setattr(nn_kernels, "nearest_bounded", lambda *a: (calls.append(a[6].shape), real(*a))[1])
    second = generation_metrics(S2, R, resume_dir=tmp_path, progress=False, return_stats=True)
    assert second["cd_search"]["r->r"]["resumed"] == len(R) and first["cd_search"]["r->r"]["resumed"] == 0
    assert second["cd_search"]["r->r"]["computed"] == first["cd_search"]["r->r"]["computed"]
    n_rows = sum(shape[0] for shape in calls)
    assert n_rows == len(R) + 2 * len(S2)  # R -> S2, S2 -> R, S2 -> S2; not R -> R
    _assert_same_metrics(second, generation_metrics(S2, R, method="matrix", progress=False))
