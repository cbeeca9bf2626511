"""generate.py's logic on a tiny trained run over a decodable synthetic artifact (tables)."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from spodify.config import GenerateConfig, TrainConfig
from spodify.pipeline.generate import find_checkpoint, load_model, resolve_shape, run_generate, slerp
from spodify.testing import make_synthetic_artifact
from spodify.training.run import train

torch.set_num_threads(1)
warnings.filterwarnings("ignore", message=".*(LeafSpec|smaller than the logging interval|weights_only).*")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("gen")
    art = make_synthetic_artifact(base / "art", n_fit=40, n_heldout=6, basis="shapes", resolution=16)
    cfg = OmegaConf.structured(TrainConfig)
    cfg.artifact_dir, cfg.d, cfg.batch_size = str(art.root), 8, 16
    cfg.model = OmegaConf.merge(cfg.model, {"width": 64, "depth": 2, "emb_dim": 32})
    cfg.guide.enabled = False
    cfg.monitor.log_every_n_steps = 10
    cfg.monitor.preview_every_n_steps = 120  # one preview, at the end: exercises decode → render → TensorBoard
    cfg.monitor.num_preview_samples = 4
    cfg.monitor.preview_sampler_steps = 8
    cfg.monitor.preview_references = 6
    cfg.monitor.preview_points = 512
    cfg.trainer.merge_with({"max_steps": 120, "val_check_interval": 60, "accelerator": "cpu", "enable_progress_bar": False})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train(cfg, run_dir=base / "run")
    preview_warnings = [str(w.message) for w in caught if "preview:" in str(w.message)]
    return {"run_dir": base / "run", "art": art, "preview_warnings": preview_warnings}


def test_training_preview_decodes_renders_and_logs(run):
    """The TensorBoard preview path for real: EMA samples → meshes → image, meshes, Chamfer to held-out shapes."""
    assert run["preview_warnings"] == []
    assert (run["run_dir"] / "previews" / "step_0000120.png").stat().st_size > 0
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run["run_dir"] / "tensorboard"), size_guidance={"images": 0, "tensors": 0})
    ea.Reload()
    tags = ea.Tags()
    assert "preview/samples" in tags["images"]
    assert "preview/mesh_0_VERTEX" in tags["tensors"] and "preview/mesh_0_FACE" in tags["tensors"]
    (chamfer,) = ea.Scalars("preview/chamfer_nn")
    # decoded R = 16 tables against the held-out ones: 1e-3…1e-2 (the exact value: tests/test_callbacks.py)
    assert chamfer.step == 120 and 1e-4 < chamfer.value < 5e-2
    assert ea.Scalars("preview/valid_fraction")[0].value > 0


def gen_cfg(run_dir: Path, **over):
    cfg = OmegaConf.structured(GenerateConfig)
    cfg.run_dir = str(run_dir)
    cfg.device = "cpu"
    cfg.progress = False
    cfg.sampler.num_steps = 8
    for k, v in over.items():
        OmegaConf.update(cfg, k, v, merge=False)
    return cfg


def test_sample_mode_writes_meshes_gallery_and_timings(run, tmp_path):
    out = run_generate(gen_cfg(run["run_dir"], num_samples=5, batch_size=2, out_dir=str(tmp_path / "s")))
    assert out == tmp_path / "s"
    res = json.loads((out / "generation.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    assert res["num_samples"] == 5 and res["sampler"]["num_steps"] == 8
    for key in ("sampling_seconds_per_object", "decoding_seconds_per_object", "seconds_per_object"):
        assert res[key] > 0
    alpha = np.load(out / "alpha.npy")
    assert alpha.shape == (5, 8) and np.isfinite(alpha).all()
    written = [m for m in res["meshes"] if m]
    # the meshes written are exactly the decodable ones among the saved α (decoded again here)
    from spodify.encoder.decode import decode_features

    again = decode_features(alpha, run["art"], progress=False)
    assert [m is not None for m in again] == [bool(f) for f in res["meshes"]]
    assert res["num_valid"] == len(written) == sum(m is not None for m in again) and len(written) >= 1
    assert written[0] == "sample_0000.obj" or written[0].startswith("sample_")
    import trimesh

    mesh = trimesh.load(out / written[0], force="mesh")
    assert len(mesh.faces) > 0 and np.all(np.abs(mesh.vertices) <= 0.5 + 1e-6)
    first = next(m for m in again if m is not None)
    assert len(mesh.faces) == len(first.faces)
    np.testing.assert_allclose(np.sort(mesh.vertices, axis=0), np.sort(first.vertices, axis=0), atol=1e-5)
    if res["gallery"]:
        assert (out / "gallery.png").stat().st_size > 0


def test_default_out_dir_and_seed_reproducible(run):
    out = run_generate(gen_cfg(run["run_dir"], num_samples=3, seed=7, gallery_max=0))
    assert out == run["run_dir"] / "samples"
    a = np.load(out / "alpha.npy")
    b_dir = run_generate(gen_cfg(run["run_dir"], num_samples=3, seed=7, batch_size=1, gallery_max=0, out_dir=str(out.parent / "again")))
    np.testing.assert_allclose(np.load(b_dir / "alpha.npy"), a, rtol=1e-5, atol=1e-6)  # batching does not change samples
    c_dir = run_generate(gen_cfg(run["run_dir"], num_samples=3, seed=8, gallery_max=0, out_dir=str(out.parent / "other")))
    assert not np.allclose(np.load(c_dir / "alpha.npy"), a)


def test_samples_are_denormalised_alpha(run):
    gen, art = load_model(find_checkpoint(run["run_dir"]), device="cpu")
    z = torch.randn(4, 8, generator=torch.Generator().manual_seed(0))
    alpha = gen.sample_alpha(z, num_steps=8)
    from spodify.diffusion.sampling import sample

    x = sample(gen.net, z, num_steps=8).numpy()
    np.testing.assert_allclose(alpha, (x + 3) / 6 * (gen.normalizer.alpha_max - gen.normalizer.alpha_min) + gen.normalizer.alpha_min)
    # The statistics are the training rows' own minimum and maximum (computed here), so α̂ = ±3 maps to them.
    np.testing.assert_array_equal(gen.normalizer.alpha_min, art.features[:, :8].min(0))
    np.testing.assert_array_equal(gen.normalizer.alpha_max, art.features[:, :8].max(0))
    extremes = np.stack([art.features[:, :8].min(0), art.features[:, :8].max(0)])
    np.testing.assert_allclose(gen.normalizer.denormalize(np.array([[-3.0] * 8, [3.0] * 8])), extremes, rtol=1e-12, atol=1e-12)


def test_interpolate_alpha_and_latent(run, tmp_path):
    art = run["art"]
    out = run_generate(gen_cfg(run["run_dir"], mode="interpolate", interpolate_ids=["0", art.split_ids("test")[1]],
                               interpolate_steps=4, interpolate_space="alpha", out_dir=str(tmp_path / "a")))
    alpha = np.load(out / "alpha.npy")
    np.testing.assert_allclose(alpha[0], art.features[0, :8])
    np.testing.assert_allclose(alpha[-1], art.rows("test", 8)[0][1])
    res = json.loads((out / "interpolation.json").read_text())
    assert res["endpoints"] == [art.ids[0], art.split_ids("test")[1]] and len(res["meshes"]) == 4

    out = run_generate(gen_cfg(run["run_dir"], mode="interpolate", interpolate_ids=[art.ids[2], "3"],
                               interpolate_steps=3, out_dir=str(tmp_path / "l"), gallery_max=0))
    assert np.load(out / "alpha.npy").shape == (3, 8)
    with pytest.raises(KeyError, match="neither a shape id"):
        resolve_shape(art, "no-such-shape")


def test_slerp_is_spherical_not_linear():
    z0, z1 = torch.randn(16, dtype=torch.float64), torch.randn(16, dtype=torch.float64)
    t = torch.linspace(0, 1, 5, dtype=torch.float64)
    zs = slerp(z0, z1, t)
    torch.testing.assert_close(zs[0], z0)
    torch.testing.assert_close(zs[-1], z1)
    # orthogonal, equal norms: the closed form cos(πt/2) e0 + sin(πt/2) e1, on the circle
    e0 = torch.zeros(16, dtype=torch.float64)
    e1 = torch.zeros(16, dtype=torch.float64)
    e0[0], e1[1] = 2.0, 2.0
    torch.testing.assert_close(slerp(e0, e1, t), torch.cos(torch.pi * t / 2)[:, None] * e0 + torch.sin(torch.pi * t / 2)[:, None] * e1)
    assert torch.allclose(slerp(e0, e1, t).norm(dim=1), torch.full((5,), 2.0, dtype=torch.float64))
    # equal norms in general position: the angle to z0 grows linearly in t, ∠(z0, slerp(t)) = t ω
    cos = lambda a, b: torch.dot(a, b) / (a.norm() * b.norm())  # noqa: E731
    z1 = z1 * (z0.norm() / z1.norm())
    zs = slerp(z0, z1, t)
    omega = torch.arccos(cos(z0, z1))
    for k, tk in enumerate(t):
        assert float(torch.arccos(torch.clamp(cos(z0, zs[k]), -1, 1))) == pytest.approx(float(tk * omega), abs=1e-6)


def test_reconstruct_mode_delegates(monkeypatch, tmp_path):
    import spodify.pipeline.reconstruct as rec

    seen = {}
    monkeypatch.setattr(rec, "run_reconstruct", lambda cfg: seen.setdefault("cfg", cfg) and tmp_path)
    cfg = OmegaConf.structured(GenerateConfig)
    cfg.mode = "reconstruct"
    assert run_generate(cfg) == tmp_path and seen["cfg"] is cfg


def test_missing_run_dir_is_explained(tmp_path):
    with pytest.raises(ValueError, match="run_dir"):
        find_checkpoint(None)
    with pytest.raises(FileNotFoundError, match="training run directory"):
        find_checkpoint(tmp_path)


@pytest.mark.slow
def test_entry_scripts_compose_and_run(run, tmp_path):
    """train.py and generate.py through Hydra's command line (one short run each)."""
    env_py = [sys.executable]
    art = run["art"]
    train_dir = tmp_path / "cli_run"
    p = subprocess.run(
        env_py + ["train.py", f"artifact_dir={art.root}", "d=8", "model=mlp_small", "guide.model.width=32", "batch_size=16",
                  "trainer.max_steps=20", "trainer.enable_progress_bar=false", "monitor.preview_every_n_steps=0",
                  "num_threads=1", f"hydra.run.dir={train_dir}"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    info = json.loads((train_dir / "run.json").read_text())
    assert info["global_step"] == 20 and info["num_parameters"] > 0 and "parameters" in p.stdout
    assert (train_dir / ".hydra" / "config.yaml").exists()
    p = subprocess.run(
        env_py + ["generate.py", f"run_dir={train_dir}", "num_samples=2", "sampler.num_steps=4", "device=cpu", "gallery_max=0",
                  f"hydra.run.dir={tmp_path / 'gen_log'}"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert "seconds per object" in p.stdout
    assert json.loads((train_dir / "samples" / "generation.json").read_text())["num_samples"] == 2


@pytest.mark.parametrize("kind", ["oracle", "gaussian"])
def test_baseline_generator_from_a_run(run, tmp_path, kind):
    """generate.py baseline=…: α from the run's training rows instead of a model, written like samples."""
    out = run_generate(gen_cfg(run["run_dir"], baseline=kind, num_samples=6, out_dir=str(tmp_path / kind)))
    res = json.loads((out / "generation.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    assert res["baseline"] == kind and res["d"] == 8 and res["num_training_rows"] == 40
    alpha = np.load(out / "alpha.npy")
    train = run["art"].features[:, :8]
    nearest = np.abs(alpha[:, None, :] - train[None]).max(axis=2).min(axis=1)
    if kind == "oracle":  # every sample is a training row
        np.testing.assert_allclose(nearest, 0.0, atol=1e-12)
    else:  # fresh draws of the Gaussian fitted to the training rows, none a training row
        from spodify.baselines import baseline_alpha

        assert nearest.min() > 1e-6
        np.testing.assert_array_equal(alpha, baseline_alpha("gaussian", train, 6, seed=0))  # the run's rows and the seed
        many = baseline_alpha("gaussian", train, 20_000, seed=1)  # and that Gaussian has the rows' mean and covariance
        cov = np.cov(train, rowvar=False)
        sd = np.sqrt(np.diag(cov))
        assert np.all(np.abs(many.mean(0) - train.mean(0)) < 5 * sd / np.sqrt(len(many)))  # 5 standard errors
        np.testing.assert_allclose(np.cov(many, rowvar=False) / np.outer(sd, sd), cov / np.outer(sd, sd), atol=0.05)
    assert res["num_valid"] == sum(1 for m in res["meshes"] if m)
    with pytest.raises(ValueError, match="mode=sample"):
        run_generate(gen_cfg(run["run_dir"], baseline=kind, mode="interpolate"))


def test_samples_key_names_everything_that_makes_the_samples(run):
    """samples_key changes with the weights, the count, the batch, the seed, every sampler setting and
    the guidance; and only with those (the same inputs give the same key)."""
    from spodify.pipeline.generate import samples_key

    gen, _ = load_model(find_checkpoint(run["run_dir"]), device="cpu")
    base = samples_key(gen, 16, 64, 0, dict(gen.sampler))
    assert samples_key(gen, 16, 64, 0, {}) == base == samples_key(load_model(find_checkpoint(run["run_dir"]), "cpu")[0], 16, 64, 0)
    others = {samples_key(gen, 17, 64, 0), samples_key(gen, 16, 32, 0), samples_key(gen, 16, 64, 1),
              samples_key(gen, 16, 64, 0, {"num_steps": 8}), samples_key(gen, 16, 64, 0, {"S_churn": 1.0}),
              samples_key(gen, 16, 64, 0, {"sigma_max": 40.0})}
    assert len(others) == 6 and base not in others
    with torch.no_grad():
        next(gen.net.parameters()).view(-1)[0] += 1e-3  # another checkpoint: the same settings, other weights
    assert samples_key(gen, 16, 64, 0) != base
    gen.guidance_interval = (0.0, 2.0)
    assert samples_key(gen, 16, 64, 0) not in (base,)

