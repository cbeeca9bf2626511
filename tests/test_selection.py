"""Representative selection: diffusion-maps math, family separation, caching, the pipeline."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
import trimesh

import spodify.metrics
from spodify.config import DataConfig, EncoderConfig
from spodify.data.procedural import generate_shape, shape_params
from spodify.data.sources import list_sources
from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.encode import store_for
from spodify.pipeline.prepare import cluster_fit_ids, encode_sources, prepare_artifact
from spodify.selection import (
    bandwidth,
    chamfer_matrix,
    cloud_seed,
    cluster_selection,
    diffusion_maps,
    kmeans_representatives,
    knn_bandwidth,
    median_bandwidth,
    select_representatives,
    surface_clouds,
)

PER_FAMILY = 5
FAMILIES = ("airplane", "pedestal", "four_legs", "torus")


def _family_meshes() -> list[tuple[str, trimesh.Trimesh]]:
    """5 each of: airplanes, pedestal chairs, four-legged chairs, tori (known structure).

    Four-legged and sled chairs are *not* both used: their Chamfer distance (the bases
    differ only below the seat) is as small as within a type (docs/selection.md).
    """
    out = [("airplane", generate_shape("airplanes", i, 0)) for i in range(PER_FAMILY)]
    want = {"pedestal": [], "four_legs": []}
    i = 0
    while min(len(v) for v in want.values()) < PER_FAMILY:
        base = shape_params("chairs", i, 0)["base"]
        if base in want and len(want[base]) < PER_FAMILY:
            want[base].append(i)
        i += 1
    for base, idx in want.items():
        out += [(base, generate_shape("chairs", j, 0)) for j in idx]
    out += [("torus", trimesh.creation.torus(0.5, 0.10 + 0.03 * k, major_sections=32, minor_sections=16)) for k in range(PER_FAMILY)]
    return out


@pytest.fixture(scope="module")
def families():
    return _family_meshes()


@pytest.fixture(scope="module")
def family_D(families):
    keys = [f"{fam}-{i}" for i, (fam, _) in enumerate(families)]
    X = surface_clouds(keys, lambda i: families[i][1], 1024, progress=False)
    D, cached = chamfer_matrix(X, keys, progress=False)
    assert not cached
    return D, np.array([fam for fam, _ in families])


@pytest.fixture(scope="module")
def family_folder(tmp_path_factory, families):
    root = tmp_path_factory.mktemp("families")
    for i, (fam, mesh) in enumerate(families):
        mesh.export(root / f"{fam}_{i:02d}.obj")
    return root


def _purity(labels: np.ndarray, truth: np.ndarray) -> float:
    return sum(Counter(truth[labels == c]).most_common(1)[0][1] for c in np.unique(labels)) / len(truth)


# --------------------------------------------------------------------------- #
# diffusion maps
# --------------------------------------------------------------------------- #
def test_diffusion_maps_solve_the_markov_eigenproblem():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(60, 3))
    D = ((P[:, None] - P[None]) ** 2).sum(-1)
    dm = diffusion_maps(D, n_eigenpairs=8, epsilon="median")
    assert dm.epsilon == pytest.approx(np.median(D[np.triu_indices(60, 1)]))
    K = np.exp(-D / dm.epsilon)
    q = K.sum(1)
    Ka = K / np.outer(q, q)  # alpha = 1
    M = Ka / Ka.sum(1, keepdims=True)  # Markov matrix, rows sum to 1
    # right eigenvectors of P, eigenvalues descending below the trivial 1
    np.testing.assert_allclose(M @ dm.eigenvectors, dm.eigenvectors * dm.eigenvalues, atol=1e-10)
    assert dm.trivial_eigenvalue == pytest.approx(1.0)
    assert np.all(np.diff(dm.eigenvalues) <= 1e-12) and dm.eigenvalues[0] < 1.0
    # π-weighted normalisation and the coordinates λ ψ
    pi = Ka.sum(1) / Ka.sum()
    np.testing.assert_allclose((pi[:, None] * dm.eigenvectors**2).sum(0), 1.0, atol=1e-10)
    np.testing.assert_allclose(dm.coordinates, dm.eigenvectors * dm.eigenvalues, atol=1e-12)
    # the reference: a general (non-symmetric) eigensolver on P itself
    ref = np.sort(np.linalg.eigvals(M).real)[::-1]
    np.testing.assert_allclose(dm.eigenvalues, ref[1:9], atol=1e-10)


def test_eigenpairs_capped_and_bandwidth_scale_free():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(20, 2))
    D = ((P[:, None] - P[None]) ** 2).sum(-1)
    dm = diffusion_maps(D)  # 64 requested, N − 1 = 19 possible
    assert dm.coordinates.shape == (20, 19)
    for rule in ("knn", "median"):
        a, b = diffusion_maps(D, epsilon=rule), diffusion_maps(1000.0 * D, epsilon=rule)
        assert b.epsilon == pytest.approx(1000.0 * a.epsilon)
        np.testing.assert_allclose(b.coordinates, a.coordinates, atol=1e-8)
    assert median_bandwidth(np.zeros((3, 3))) == 1.0
    # knn rule: median over points of the k-th nearest other point's distance
    x = np.arange(10.0)
    L = (x[:, None] - x[None]) ** 2  # neighbours at 1, 1, 4, 4, ... (ends: 1, 4, 9, ...)
    assert knn_bandwidth(L, k=2) == 1.0 and knn_bandwidth(L, k=3) == 4.0
    assert bandwidth(L, "knn") == knn_bandwidth(L, 7) and bandwidth(L, 0.5) == 0.5
    assert knn_bandwidth(np.zeros((4, 4))) == 1.0  # all duplicates: falls back
    with pytest.raises(ValueError):
        bandwidth(L, "silverman")


def test_alpha_one_removes_the_sampling_density():
    """Coifman–Lafon: with α = 1 a non-uniformly sampled circle still embeds as a circle."""
    rng = np.random.default_rng(0)
    u = rng.random(400)
    theta = 2 * np.pi * (u + 0.15 * np.sin(2 * np.pi * u))  # density varies along the circle
    P = np.c_[np.cos(theta), np.sin(theta)]
    D = ((P[:, None] - P[None]) ** 2).sum(-1)

    def radius_spread(alpha):
        psi = diffusion_maps(D, n_eigenpairs=2, epsilon=0.05, alpha=alpha).eigenvectors
        r = np.linalg.norm(psi, axis=1)
        return r.std() / r.mean()

    assert radius_spread(1.0) < 0.1
    assert radius_spread(0.0) > 0.3  # the density-dependent Laplacian distorts it


def test_kmeans_representative_is_the_member_nearest_the_centroid():
    Z = np.array([[0.0, 0], [0.1, 0], [0.25, 0], [10, 0], [10.3, 0], [10.1, 0.05]])
    reps, labels = kmeans_representatives(Z, 2, seed=0)
    assert reps.tolist() == [1, 5]  # centroids 0.1167 and 10.133
    assert labels.tolist() == [0, 0, 0, 1, 1, 1]
    # fewer distinct points than clusters: still n distinct representatives
    Zd = np.array([[0.0, 0]] * 4 + [[1.0, 0]] * 4)
    reps, labels = kmeans_representatives(Zd, 3, seed=0)
    assert len(set(reps.tolist())) == 3 and np.bincount(labels).sum() == 8 and labels.max() == 2
    assert kmeans_representatives(Z, 6)[0].tolist() == list(range(6))
    with pytest.raises(ValueError):
        kmeans_representatives(Z, 7)


# --------------------------------------------------------------------------- #
# known structure: families
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clusters_separate_families_with_one_representative_each(family_D, seed):
    D, truth = family_D
    sel = cluster_selection(D, len(FAMILIES), seed=seed)
    assert _purity(sel.labels, truth) == 1.0
    assert sorted(truth[sel.representatives]) == sorted(FAMILIES)
    assert sel.cluster_sizes.tolist() == [PER_FAMILY] * len(FAMILIES)
    # each representative is in its own cluster
    assert sel.labels[sel.representatives].tolist() == list(range(len(FAMILIES)))


def test_selection_is_deterministic_per_seed(family_D):
    D, _ = family_D
    a = [cluster_selection(D, 7, seed=3).representatives.tolist() for _ in range(2)]
    assert a[0] == a[1]


# --------------------------------------------------------------------------- #
# clouds and the cached, resumable Chamfer matrix
# --------------------------------------------------------------------------- #
def test_clouds_depend_on_the_key_only(tmp_path, families):
    meshes = [m for _, m in families[:3]]
    a = surface_clouds(["k0", "k1", "k2"], lambda i: meshes[i], 256, cache_dir=tmp_path, progress=False)
    b = surface_clouds(["k2", "k0"], lambda i: meshes[[2, 0][i]], 256, progress=False)
    np.testing.assert_array_equal(a[[2, 0]], b)
    assert np.abs(a).max() <= 0.5 + 1e-6  # unit cube
    assert cloud_seed("k0") != cloud_seed("k1")
    # cached: the loader is not called again
    c = surface_clouds(["k0", "k1", "k2"], lambda i: 1 / 0, 256, cache_dir=tmp_path, progress=False)
    np.testing.assert_array_equal(a, c)


def test_select_representatives_returns_a_record_and_writes_only_its_caches(tmp_path, families):
    ids = [f"{fam}-{i}" for i, (fam, _) in enumerate(families)]
    meshes = [m for _, m in families]
    keys = [f"key{i}" for i in range(len(ids))]
    sel = select_representatives(ids, keys, lambda i: meshes[i], 4, seed=0, n_points=256, cache_dir=tmp_path / "c", progress=False)
    assert len(sel.ids) == 4 and [i for i in ids if i in sel.ids] == sel.ids  # candidates' order
    rec = sel.to_json()
    assert rec["ids"] == sel.ids and sum(rec["cluster_sizes"]) == len(ids) and len(rec["labels"]) == len(ids)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]  # no selection.json, no picture: the pipeline writes those
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["chamfer", "clouds"]


def test_chamfer_matrix_is_cached_and_resumes(tmp_path, monkeypatch, families):
    """The selection's matrix resumes through the Chamfer engine's tiles and is kept by its keys."""
    from spodify.metrics import nn_kernels

    rng = np.random.default_rng(0)
    X = rng.random((70, 64, 3)).astype(np.float32)
    keys = [f"key{i}" for i in range(70)]
    ref = spodify.metrics.pairwise_chamfer(X, progress=False)
    real = nn_kernels.chamfer_pairs
    calls = []

    def flaky(*a):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # killed in the middle of the third tile
        return real(*a)

    monkeypatch.setattr(spodify.metrics.chamfer, "default_threads", lambda: 1)
    monkeypatch.setattr(nn_kernels, "chamfer_pairs", flaky)
    with pytest.raises(KeyboardInterrupt):
        chamfer_matrix(X, keys, cache_dir=tmp_path, progress=False)
    assert len(list(tmp_path.glob("*.parts/*.npy"))) == 2  # the first two tiles survived
    calls.clear()
    monkeypatch.setattr(nn_kernels, "chamfer_pairs", lambda *a: (calls.append(1), real(*a))[1])
    D, cached = chamfer_matrix(X, keys, cache_dir=tmp_path, progress=False)
    total = len(calls) + 2
    assert not cached and len(calls) == total - 2 and total > 3  # the two finished tiles reused
    np.testing.assert_allclose(D, ref, rtol=1e-6, atol=1e-9)
    assert np.all(np.diag(D) == 0) and np.array_equal(D, D.T)
    assert not list(tmp_path.glob("*.parts"))
    # cached by its keys: no cloud, no Chamfer needed
    monkeypatch.setattr(nn_kernels, "chamfer_pairs", lambda *a: 1 / 0)
    D2, cached = chamfer_matrix(lambda: 1 / 0, keys, cache_dir=tmp_path, n_points=64, progress=False)
    assert cached and np.array_equal(D, D2)
    # another key order is another matrix (its clouds are needed)
    with pytest.raises(ZeroDivisionError):
        chamfer_matrix(lambda: 1 / 0, keys[::-1], cache_dir=tmp_path, n_points=64, progress=False)


# --------------------------------------------------------------------------- #
# the pipeline
# --------------------------------------------------------------------------- #
@pytest.mark.slow
def test_prepare_artifact_with_cluster_selection(family_folder, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    enc = EncoderConfig(resolution=16, workers=0)
    data = DataConfig(name="fam", source="folder", root=str(family_folder), validation_fraction=0.0, test_fraction=0.0, select="cluster", select_n=4, seed=0)
    art_dir = prepare_artifact(data, enc, cache, progress=False)
    art = SpectralArtifact.load(art_dir)
    assert len(art.ids) == 4 and len(art.split_ids("projected")) == 16
    assert art.meta["num_projected"] == 16 and art.meta["num_validation"] == art.meta["num_test"] == 0
    assert sorted(i.split("_")[0] for i in art.ids) == sorted(["airplane", "pedestal", "four", "torus"])

    rec = json.loads((art_dir / "selection.json").read_text())
    cands = rec["candidates"]
    assert rec["ids"] == art.ids == [c for c in cands if c in set(rec["ids"])]  # candidates' order
    assert len(cands) == 20 and len(rec["labels"]) == 20
    assert rec["cluster_sizes"] == [5, 5, 5, 5]
    for rep, size in zip(rec["ids"], rec["cluster_sizes"]):
        members = [c for c, lab in zip(cands, rec["labels"]) if lab == rec["labels"][cands.index(rep)]]
        assert len(members) == size and len({m.split("_")[0] for m in members}) == 1  # pure
    assert np.asarray(rec["embedding"]).shape == (20, 19)
    assert len(rec["eigenvalues"]) == 19 and rec["epsilon"] > 0
    assert {"chamfer_total_s", "diffusion_maps_s", "kmeans_s", "total_s"} <= set(rec["timing"])
    assert (art_dir / "diffusion_map.png").stat().st_size > 1000
    assert not list(art_dir.glob("*.tmp*"))

    # rerun: selection.json is reused; without it, the cached Chamfer matrix (no mesh, no CD)
    store = store_for(enc, cache)
    keys = encode_sources(list_sources(data), store, workers=0, progress=False).keys
    monkeypatch.setattr(spodify.metrics, "pairwise_chamfer", lambda *a, **k: 1 / 0)
    monkeypatch.setattr("spodify.data.sources.ShapeSource.load", lambda self: 1 / 0)
    assert cluster_fit_ids(cands, data, store, keys, art_dir, progress=False) == art.ids
    (art_dir / "selection.json").unlink()
    assert cluster_fit_ids(cands, data, store, keys, art_dir, progress=False) == art.ids
    assert json.loads((art_dir / "selection.json").read_text())["chamfer_cached"] is True
    # another seed: still one representative per family, and deterministic
    other = tmp_path / "other"
    other.mkdir()
    data1 = DataConfig(**{**data.__dict__, "seed": 1})
    a = cluster_fit_ids(cands, data1, store, keys, other, progress=False)
    (other / "selection.json").unlink()
    assert cluster_fit_ids(cands, data1, store, keys, other, progress=False) == a
    assert sorted(i.split("_")[0] for i in a) == sorted(["airplane", "pedestal", "four", "torus"])
    # a bad n is refused
    with pytest.raises(ValueError, match="select_n"):
        cluster_fit_ids(cands, DataConfig(**{**data.__dict__, "select_n": 21}), store, keys, None, progress=False)
