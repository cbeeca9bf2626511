"""PreviewCallback: when it fires, what it decodes and writes, and its Chamfer against a brute-force reference."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from spodify.encoder.decode import decode_features
from spodify.metrics.pointclouds import meshes_to_pointclouds
from spodify.testing import make_synthetic_artifact
from spodify.training.callbacks import PreviewCallback

D = 8


@pytest.fixture(scope="module")
def art(tmp_path_factory):
    return make_synthetic_artifact(tmp_path_factory.mktemp("cb") / "art", n_fit=12, n_heldout=4, basis="shapes", resolution=16)


class FixedSampler:
    """Stands in for SpoDifyModule: sample_alpha returns chosen α (decodable shapes of the artifact)."""

    def __init__(self, alpha: np.ndarray) -> None:
        self.alpha, self.d, self.calls = alpha, alpha.shape[1], []

    def sample_alpha(self, latents: torch.Tensor, num_steps: int = 32) -> np.ndarray:
        self.calls.append((tuple(latents.shape), num_steps))
        return self.alpha[: latents.shape[0]]


def _trainer(art, step: int):
    return SimpleNamespace(datamodule=SimpleNamespace(artifact=art, d=D), logger=None, global_step=step, is_global_zero=True)


def _chamfer_reference(a: np.ndarray, b: np.ndarray) -> float:
    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float(np.mean(da**2) + np.mean(db**2))


def test_preview_metrics_equal_a_brute_force_reference(art, tmp_path):
    module = FixedSampler(art.features[:4, :D])
    cb = PreviewCallback(every_n_steps=10, num_samples=4, sampler_steps=5, num_points=512, num_references=4, out_dir=tmp_path)
    metrics = cb.preview(_trainer(art, 10), module, 10)
    assert module.calls == [((4, D), 5)]
    meshes = decode_features(art.features[:4, :D], art, progress=False)
    valid = [m for m in meshes if m is not None and len(m.faces) > 0]
    assert metrics["preview/valid_fraction"] == len(valid) / 4 and len(valid) >= 3
    refs = [m for m in decode_features(art.rows("validation", D)[0][:4], art, progress=False) if m is not None and len(m.faces) > 0]
    P = meshes_to_pointclouds(valid, 512, seed=2, normalization=None, progress=False).astype(np.float64)
    Q = meshes_to_pointclouds(refs, 512, seed=1, normalization=None, progress=False).astype(np.float64)
    want = np.mean([min(_chamfer_reference(p, q) for q in Q) for p in P])
    assert metrics["preview/chamfer_nn"] == pytest.approx(want, rel=1e-4)
    assert (tmp_path / "step_0000010.png").stat().st_size > 0
    assert cb.last["step"] == 10 and len(cb.last["meshes"]) == 4


def test_samples_equal_to_references_score_lower(art):
    """Held-out α previewed against the held-out shapes: nearer than fit shapes are (a known ordering)."""
    cb = PreviewCallback(num_samples=4, num_points=512, num_references=4)
    same = cb.preview(_trainer(art, 1), FixedSampler(art.rows("validation", D)[0][:4]), 1)["preview/chamfer_nn"]
    other = cb.preview(_trainer(art, 2), FixedSampler(art.features[4:8, :D]), 2)["preview/chamfer_nn"]
    assert same < other


def test_fires_every_n_steps_on_rank_zero_only(art):
    cb = PreviewCallback(every_n_steps=3, num_samples=2, num_points=128, num_references=2)
    seen = []
    cb.preview = lambda trainer, module, step: seen.append(step)  # type: ignore[method-assign]
    module = FixedSampler(art.features[:2, :D])
    for step in range(0, 10):
        cb.on_train_batch_end(_trainer(art, step), module, None, None, step)
    assert seen == [3, 6, 9]
    other_rank = SimpleNamespace(**{**vars(_trainer(art, 6)), "is_global_zero": False})
    cb.on_train_batch_end(other_rank, module, None, None, 6)
    assert seen == [3, 6, 9]
    PreviewCallback(every_n_steps=0).on_train_batch_end(_trainer(art, 6), module, None, None, 6)  # disabled: no error


def test_a_failing_decoder_warns_once_and_never_stops_training(art, monkeypatch):
    import spodify.encoder.decode as dec

    monkeypatch.setattr(dec, "decode_features", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("no decoder")))
    cb = PreviewCallback(num_samples=2)
    with pytest.warns(UserWarning, match="preview: decoding skipped"):
        assert cb.preview(_trainer(art, 1), FixedSampler(art.features[:2, :D]), 1) == {}
    assert cb.preview(_trainer(art, 2), FixedSampler(art.features[:2, :D]), 2) == {}  # the second time silently
