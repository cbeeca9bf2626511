"""Baseline generators (spodify.baselines) and the artifact's row roles they draw from."""

from __future__ import annotations

import numpy as np
import pytest

from spodify.baselines import GaussianAlpha, baseline_alpha, oracle_alpha


def _correlated(n: int = 4000, d: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((d, d)) * np.array([3.0, 2.0, 1.0, 0.5, 0.1, 0.0])  # rank-deficient: last column 0
    mean = rng.standard_normal(d)
    return mean + rng.standard_normal((n, d)) @ A.T, mean, A @ A.T


def test_gaussian_fit_recovers_mean_and_covariance() -> None:
    alpha, mean, cov = _correlated()
    g = GaussianAlpha.fit(alpha)
    np.testing.assert_allclose(g.covariance, np.cov(alpha, rowvar=False), atol=1e-10)  # the factor is exact
    x = g.sample(200_000, seed=1)
    # sampling error of a covariance entry ~ sqrt(2/n)·scale: 200k draws → ≤ 1 % of the largest variance
    np.testing.assert_allclose(x.mean(0), alpha.mean(0), atol=0.02 * np.sqrt(cov.diagonal().max()))
    np.testing.assert_allclose(np.cov(x, rowvar=False), np.cov(alpha, rowvar=False), atol=0.01 * cov.diagonal().max())


def test_gaussian_is_deterministic_per_seed_and_handles_rank_deficiency() -> None:
    alpha, _, _ = _correlated(n=50)
    g = GaussianAlpha.fit(alpha)
    assert np.array_equal(g.sample(5, seed=3), g.sample(5, seed=3))
    assert not np.array_equal(g.sample(5, seed=3), g.sample(5, seed=4))
    assert np.all(np.isfinite(g.factor))  # a zero-variance direction gives a zero column, not NaN


def test_gaussian_needs_two_rows() -> None:
    with pytest.raises(ValueError, match="at least 2"):
        GaussianAlpha.fit(np.zeros((1, 3)))


def test_oracle_draws_training_rows_without_replacement() -> None:
    alpha = np.arange(40.0).reshape(20, 2)
    rows, idx = oracle_alpha(alpha, 20, seed=0)
    assert sorted(idx.tolist()) == list(range(20))
    np.testing.assert_array_equal(rows, alpha[idx])
    with pytest.raises(ValueError, match="unknown baseline"):
        baseline_alpha("gauss", alpha, 3)


def test_training_rows_never_include_the_references(tmp_path) -> None:
    """train_rows=all adds the projected rows, never a validation or test row; each split reads its own rows."""
    from spodify.encoder.artifact import SpectralArtifact

    r = 4
    art = SpectralArtifact(
        root=tmp_path, features=np.ones((3, r)), singular_values=np.ones(r), ids=["f0", "f1", "f2"], meta={},
        split_features={"projected": np.full((1, r), 3.0), "validation": np.full((1, r), 2.0), "test": np.full((1, r), 5.0)},
        split_ids_={"projected": ["u0"], "validation": ["v0"], "test": ["t0"]},
    )
    assert art.split_ids("test") == ["t0"] and art.split_ids("validation") == ["v0"]
    np.testing.assert_array_equal(art.rows("test", 2)[0], [[5.0, 5.0]])
    a, ids = art.training_rows(2)
    assert ids == ["f0", "f1", "f2"] and a.shape == (3, 2)
    a, ids = art.training_rows(2, include_projected=True)
    assert ids == ["f0", "f1", "f2", "u0"]
    np.testing.assert_array_equal(a[-1], [3.0, 3.0])

