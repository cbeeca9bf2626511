"""SpectralDataModule's two batch paths (on-device index batches, torch DataLoader) give the same data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from spodify.testing import make_synthetic_artifact
from spodify.training.datamodule import SpectralDataModule


@pytest.fixture(scope="module")
def art(tmp_path_factory):
    return make_synthetic_artifact(tmp_path_factory.mktemp("dm") / "a", n_fit=40, n_heldout=6, coeff_shape=(8, 8, 8))


def _epoch_rows(loader, n_batches: int) -> np.ndarray:
    rows = []
    for i, batch in enumerate(loader):
        if i == n_batches:
            break
        b = batch[0] if isinstance(batch, (list, tuple)) else batch
        rows.append(b.numpy())
    return np.concatenate(rows)


def _row_set(x: np.ndarray) -> list[tuple]:
    return sorted(map(tuple, np.round(x, 5)))


def test_dataloader_path_gives_the_normalised_training_rows(art):
    on = SpectralDataModule(d=12, batch_size=8, artifact_dir=art.root, on_device=True)
    off = SpectralDataModule(d=12, batch_size=8, artifact_dir=art.root, on_device=False)
    on.setup("fit")
    off.setup("fit")
    want = on.normalizer.normalize(art.features[:, :12]).astype(np.float32)
    np.testing.assert_allclose(off.train_alpha.numpy(), want, rtol=1e-6, atol=1e-6)
    # one pass of the DataLoader: 5 batches of 8 that are a permutation of the 40 rows
    rows = _epoch_rows(off.train_dataloader(), 5)
    assert rows.shape == (40, 12)
    assert _row_set(rows) == _row_set(want)
    assert not np.allclose(rows, want)  # shuffled
    # the on-device path covers the same rows in its first pass
    assert _row_set(_epoch_rows(on.train_dataloader(), 5)) == _row_set(want)
    # validation: the validation split's rows in order (never a test row), the same on both paths
    val_off = np.concatenate([b[0].numpy() for b in off.val_dataloader()])
    val_on = np.concatenate([b.numpy() if torch.is_tensor(b) else b[0].numpy() for b in on.val_dataloader()])
    np.testing.assert_allclose(val_off, on.normalizer.normalize(art.rows("validation", 12)[0]), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(val_on, val_off)


def test_an_artifact_dir_reports_what_its_build_left_out(art, capsys, tmp_path):
    import json
    import shutil

    copy = tmp_path / "a"
    shutil.copytree(art.root, copy)
    meta = json.loads((copy / "meta.json").read_text())
    meta["failures"] = [{"id": "x", "source": "/data/x.obj", "reason": "no interior"}]
    (copy / "meta.json").write_text(json.dumps(meta))
    from spodify.encoder.artifact import artifact_content_hash

    (copy / "content_hash.txt").write_text(artifact_content_hash(copy))  # as if its build had recorded the failure
    SpectralDataModule(d=4, batch_size=8, artifact_dir=copy).setup("fit")
    out = capsys.readouterr().out
    assert "/data/x.obj: no interior" in out and "1 left out" in out


@pytest.mark.parametrize("kind", ["minmax", "standard", "global"])
def test_the_datamodule_applies_the_normalisation_it_is_given(art, kind):
    """train_alpha and val_alpha are α̂ of the requested kind, each computed here from the features."""
    dm = SpectralDataModule(d=12, batch_size=8, artifact_dir=art.root, alpha_normalization=kind)
    dm.setup("fit")
    x, ho = art.features[:, :12], art.rows("validation", 12)[0]
    if kind == "minmax":
        lo, scale = x.min(0), (x.max(0) - x.min(0)) / 6
        centre = lo + 3 * scale
    else:
        centre = x.mean(0)
        scale = x.std(0) if kind == "standard" else np.full(12, np.sqrt(np.mean(x.var(0))))
    np.testing.assert_allclose(dm.train_alpha.numpy(), (x - centre) / scale, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(dm.val_alpha.numpy(), (ho - centre) / scale, rtol=1e-5, atol=1e-5)
    assert dm.sigma_data == pytest.approx(float(((x - centre) / scale).std(ddof=1)), rel=1e-5)  # torch.std: n − 1
