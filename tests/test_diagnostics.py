"""spectrum.csv and reconstruction_error.csv against the same numbers computed another way (explicit X − α_d V_dᵀ)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from spodify.config import DataConfig, EncoderConfig
from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.store import CoefficientStore
from spodify.pipeline.prepare import prepare_artifact
from spodify.viz.diagnostics import truncation_grid


@pytest.fixture(scope="module")
def art(tmp_path_factory):
    data = DataConfig(num_shapes=16, validation_fraction=0.125, test_fraction=0.125)
    # store_projected=full: _matrices reads the held-out rows from the store
    enc = EncoderConfig(resolution=16, workers=0, pictures=False, store_projected="full")
    return SpectralArtifact.load(prepare_artifact(data, enc, tmp_path_factory.mktemp("diag"), progress=False))


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _matrices(art):
    store = CoefficientStore(art.meta["store"], art.meta["row_settings"])
    X = store.matrix(art.meta["row_keys"]["fit"]).rows(0, len(art.ids)).astype(np.float64)
    keys = [k for s in ("projected", "validation", "test") for k in art.meta["row_keys"][s]]
    assert len(keys) == 4  # 2 validation + 2 test rows: rel_l2_heldout covers every row outside the basis
    H = store.matrix(keys).rows(0, len(keys)).astype(np.float64)
    return X, H


def test_truncation_grid():
    assert truncation_grid(9) == [1, 2, 4, 8, 9]
    assert truncation_grid(600) == [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 600]
    assert truncation_grid(1000) == [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 786, 1000]


def test_spectrum_csv_is_the_svd_of_the_fit_rows(art):
    X, _ = _matrices(art)
    s = np.linalg.svd(X, compute_uv=False)[: art.rank]
    rows = _rows(art.root / "spectrum.csv")
    assert [int(r["i"]) for r in rows] == list(range(1, art.rank + 1))
    sigma = np.array([float(r["sigma"]) for r in rows])
    np.testing.assert_allclose(sigma, s, rtol=1e-4)
    np.testing.assert_allclose([float(r["sigma_sq"]) for r in rows], s**2, rtol=2e-4)
    np.testing.assert_allclose([float(r["cumulative_energy"]) for r in rows], np.cumsum(s**2) / (X**2).sum(), rtol=1e-4)


def test_reconstruction_error_csv_equals_explicit_residuals(art):
    X, H = _matrices(art)
    assert len(H) == 4 and len(X) == 12  # 16 shapes: 2 validation + 2 test held out
    V, A = np.asarray(art.basis(), dtype=np.float64), np.asarray(art.features, dtype=np.float64)
    rows = _rows(art.root / "reconstruction_error.csv")
    assert [int(r["d"]) for r in rows] == truncation_grid(art.rank)
    for r in rows:
        d = int(r["d"])
        fit_res = X - A[:, :d] @ V[:, :d].T
        ho_res = H - (H @ V[:, :d]) @ V[:, :d].T
        want_fit = np.linalg.norm(fit_res) / np.linalg.norm(X)
        want_ho = np.linalg.norm(ho_res) / np.linalg.norm(H)  # denominator: the held-out rows' own norm
        assert float(r["rel_l2_fit"]) == pytest.approx(want_fit, rel=1e-3, abs=1e-6), d
        assert float(r["rel_l2_heldout"]) == pytest.approx(want_ho, rel=1e-3), d
        assert float(r["linf_fit"]) == pytest.approx(np.abs(fit_res).max(), rel=1e-3, abs=1e-6), d
    # full rank: the fit rows are reproduced, the held-out ones are not (they are outside the span)
    assert float(rows[-1]["rel_l2_fit"]) < 1e-5 and float(rows[-1]["rel_l2_heldout"]) > 1e-3
    assert (art.root / "spectrum.png").stat().st_size > 0
