"""The auction EMD against scipy's exact assignment on small clouds."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from spodify.metrics import generation_metrics, pairwise_emd
from spodify.metrics.emd_kernels import emd_pairs


def exact_emd(a: np.ndarray, b: np.ndarray) -> float:
    c = cdist(a, b)
    r, s = linear_sum_assignment(c)
    return float(c[r, s].mean())


def clouds(rng: np.random.Generator, n: int, p: int) -> np.ndarray:
    """Noisy samples of stretched spheres: surface-like clouds inside the unit cube."""
    v = rng.normal(size=(n, p, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return 0.4 * v * rng.uniform(0.3, 1.0, size=(n, 1, 3)) + rng.normal(0, 0.01, size=(n, p, 3))


@pytest.mark.parametrize("eps", [1e-2, 1e-3])
def test_auction_is_a_true_assignment_within_eps_of_exact(eps):
    rng = np.random.default_rng(0)
    X, Y = clouds(rng, 4, 96), clouds(rng, 3, 96)
    ii, jj = [a.ravel().astype(np.int64) for a in np.meshgrid(np.arange(4), np.arange(3), indexing="ij")]
    got, lower = np.empty(len(ii)), np.empty(len(ii))
    emd_pairs(X, Y, ii, jj, eps, 5.0, got, lower)
    ref = np.array([exact_emd(X[i], Y[j]) for i, j in zip(ii, jj)])
    # primal: a permutation (>= exact, float32 costs); eps-CS: <= exact + eps; dual: <= exact
    assert np.all(got >= ref * (1 - 1e-6)) and np.all(got <= ref + eps * (1 + 1e-6))
    assert np.all(lower <= ref * (1 + 1e-6))
    rel = np.abs(got / ref - 1)
    assert rel.max() <= eps / ref.min()
    np.testing.assert_allclose(pairwise_emd(X, Y, method="auction", eps=eps, progress=False), got.reshape(4, 3))


def test_auction_known_values_and_symmetric_matrix():
    rng = np.random.default_rng(1)
    a = rng.random((40, 3))
    t = np.array([0.3, -0.4, 0.0])  # W1 of a translation is |t| = 0.5
    X = np.stack([a, a[rng.permutation(40)]])
    d = pairwise_emd(X, np.stack([a + t]), method="auction", eps=1e-5, progress=False)
    np.testing.assert_allclose(d[:, 0], 0.5, rtol=1e-5)
    S = pairwise_emd(X, method="auction", progress=False, threads=2)
    assert S.shape == (2, 2) and np.all(np.diag(S) == 0.0) and S[0, 1] == S[1, 0] and S[0, 1] < 1e-4  # a permutation
    with pytest.raises(ValueError, match="equal point counts"):
        pairwise_emd(X, rng.random((1, 30, 3)), method="auction", progress=False)
    with pytest.raises(ValueError, match="unknown EMD method"):
        pairwise_emd(X, method="hungarian")
    with pytest.raises(ValueError, match="eps must be positive"):
        pairwise_emd(X, method="auction", eps=0.0)


def test_generation_metrics_emd_option_uses_the_auction():
    rng = np.random.default_rng(2)
    S, R = clouds(rng, 3, 64), clouds(rng, 3, 64)
    res = generation_metrics(S, R, progress=False, emd=True, return_matrices=True)
    assert res["emd_method"] == "auction" and res["emd_eps"] == 1e-4
    ref = np.array([[exact_emd(a, b) for b in R] for a in S])
    assert np.all(res["d_sr_emd"] >= ref * (1 - 1e-6)) and np.all(res["d_sr_emd"] <= ref + 1e-4)
    assert "mmd_emd" in res and "nna_emd" in res and "cov_emd" in res
    assert "mmd_emd" not in generation_metrics(S, R, progress=False)  # off by default


def test_evaluate_config_emd_keys_reach_the_metrics(tmp_path):
    """evaluate.py's emd / emd_method / emd_eps keys, through evaluate_sets to
    generation_metrics: the method and eps are recorded and the values obey them."""
    import json

    import trimesh

    from spodify.config import EvaluateConfig
    from spodify.pipeline.evaluate import evaluate_sets, pointclouds

    samples = [trimesh.creation.box(extents=(a, 0.6, 0.4)) for a in (0.5, 0.9)]
    refs = [trimesh.creation.icosphere(2, radius=r) for r in (0.3, 0.45)]
    base = dict(n_points=40, device="cpu", progress=False, cache_dir=str(tmp_path / "cache"), chamfer_threads=1)
    off = evaluate_sets(samples, refs, tmp_path / "off", cfg=EvaluateConfig(**base))
    assert "mmd_emd" not in off and "emd_method" not in off
    exact = evaluate_sets(samples, refs, tmp_path / "exact", cfg=EvaluateConfig(**base, emd=True, emd_method="exact"))
    assert exact["emd_method"] == "exact" and "emd_eps" not in exact
    auction = evaluate_sets(samples, refs, tmp_path / "auction",
                            cfg=EvaluateConfig(**base, emd=True, emd_method="auction", emd_eps=0.01))
    assert auction["emd_method"] == "auction" and auction["emd_eps"] == 0.01
    assert json.loads((tmp_path / "auction" / "metrics.json").read_text())["emd_eps"] == 0.01
    # MMD-EMD: the mean over references of the nearest sample's EMD; the auction's EMDs lie
    # in [exact, exact + eps], so its MMD does too
    s_pc, _ = pointclouds(samples, 40, 0, "unit_cube", "s")
    r_pc, _ = pointclouds(refs, 40, 0 + 1_000_003, "unit_cube", "r")
    ref = np.array([[exact_emd(a, b) for b in r_pc] for a in s_pc]).min(axis=0).mean()
    assert exact["mmd_emd"] == pytest.approx(ref, rel=1e-9)
    assert ref * (1 - 1e-6) <= auction["mmd_emd"] <= ref + 0.01
