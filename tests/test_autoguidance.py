"""Autoguidance end to end: a guide trained beside the main network, checkpointed, resumed, sampled."""

from __future__ import annotations

import copy
import json
import warnings

import numpy as np
import pytest
import torch

from spodify.diffusion.generator import Generator
from spodify.testing import make_synthetic_artifact
from spodify.training.run import train
from tests.test_training import tiny_cfg

torch.set_num_threads(1)
warnings.filterwarnings("ignore", message=".*(LeafSpec|smaller than the logging interval|weights_only).*")

def _reference_sample(net, guide, w: float, lo: float, hi: float, z: torch.Tensor, num_steps: int, sigma_min: float,
                      sigma_max: float, rho: float) -> torch.Tensor:
    """EDM's deterministic Heun sampler (Karras et al. 2022, Algorithm 1) on the autoguided denoiser
    D = D_guide + w (D_net − D_guide) for lo ≤ σ ≤ hi (D_net elsewhere), written out here from the
    papers, not through spodify.diffusion.sampling: float64 state, networks called in float32."""
    t = [(sigma_max ** (1 / rho) + i / (num_steps - 1) * (sigma_min ** (1 / rho) - sigma_max ** (1 / rho))) ** rho
         for i in range(num_steps)] + [0.0]

    def D(x: torch.Tensor, sigma: float) -> torch.Tensor:
        s = torch.full((x.shape[0],), sigma, dtype=torch.float32)
        d_net = net(x.float(), s).double()
        if not lo <= sigma <= hi:
            return d_net
        d_guide = guide(x.float(), s).double()
        return d_guide + w * (d_net - d_guide)

    x = z.double() * t[0]
    with torch.no_grad():
        for i in range(num_steps):
            d = (x - D(x, t[i])) / t[i]
            x_next = x + (t[i + 1] - t[i]) * d
            if t[i + 1] > 0:
                x_next = x + (t[i + 1] - t[i]) * 0.5 * (d + (x_next - D(x_next, t[i + 1])) / t[i + 1])
            x = x_next
    return x


def _schedule(gen) -> dict:
    return {k: float(gen.sampler[k]) for k in ("sigma_min", "sigma_max", "rho")}


GUIDE = {"guide.enabled": True, "guide.weight": 2.0, "guide.model.width": 16, "guide.model.depth": 1, "guide.model.emb_dim": 8}


@pytest.fixture(scope="module")
def art(tmp_path_factory):
    return make_synthetic_artifact(tmp_path_factory.mktemp("art") / "a", n_fit=48, n_heldout=8, coeff_shape=(8, 8, 8))


@pytest.fixture(scope="module")
def guided_run(art, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("guided")
    train(tiny_cfg(art.root, **{"trainer.max_steps": 60, **GUIDE}), run_dir=run_dir)
    return run_dir


def _state(run_dir):
    return torch.load(run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)


def test_the_guide_trains_and_is_saved(art, guided_run):
    from spodify.training.module import SpoDifyModule

    ckpt = _state(guided_run)
    sd = ckpt["state_dict"]
    cfg = tiny_cfg(art.root, **GUIDE)

    def initial_state() -> dict:  # the run's initialisation: train() seeds with cfg.seed before building
        torch.manual_seed(int(cfg.seed))
        return {k: v.detach().clone() for k, v in SpoDifyModule.from_config(cfg).named_parameters()}  # trainable only

    init = initial_state()
    assert all(torch.equal(v, initial_state()[k]) for k, v in init.items())  # the init is reproducible
    for name in ("guide.model.out.weight", "guide_ema.model.out.weight"):
        assert name in sd, name
    # trained: every guide tensor moved from its initialisation, and its EMA from the raw weights
    guide_keys = [k for k in init if k.startswith("guide.model.")]
    assert guide_keys and all(not torch.equal(sd[k], init[k]) for k in guide_keys), guide_keys
    assert not torch.equal(sd["guide_ema.model.out.weight"], sd["guide.model.out.weight"])
    assert ckpt["guide_optimizer"]["state"], "the guide's AdamW moments are in the checkpoint"
    record = json.loads((guided_run / "run.json").read_text())["guide"]
    assert record["weight"] == 2.0 and record["model"]["width"] == 16 and record["num_parameters"] > 0
    n_guide = sum(v.numel() for k, v in sd.items() if k.startswith("guide.model."))
    n_main = sum(v.numel() for k, v in sd.items() if k.startswith("net.model."))
    assert n_guide < n_main / 4  # a weaker network


def test_training_logs_the_guide_loss(guided_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(guided_run / "tensorboard"))
    ea.Reload()
    assert "train/guide_loss" in ea.Tags()["scalars"]
    assert all(np.isfinite(e.value) and e.value > 0 for e in ea.Scalars("train/guide_loss"))


def test_the_generator_samples_with_the_runs_guidance(guided_run):
    gen = Generator.from_checkpoint(guided_run / "checkpoints" / "last.ckpt", device="cpu")
    assert gen.guide is not None and gen.guidance == 2.0
    sd = _state(guided_run)["state_dict"]
    torch.testing.assert_close(gen.guide.model.out.weight, sd["guide_ema.model.out.weight"])
    z = torch.randn(4, gen.d, generator=torch.Generator().manual_seed(0))
    expected = _reference_sample(gen.net, gen.guide, 2.0, 0.0, 1.0, z, 8, **_schedule(gen))
    np.testing.assert_allclose(gen.sample_alpha(z, num_steps=8), gen.normalizer.denormalize(expected.numpy()), rtol=1e-6, atol=1e-9)
    # guidance=1 is the main network alone; other weights give other samples
    alone = gen.normalizer.denormalize(_reference_sample(gen.net, gen.guide, 1.0, 0.0, 1.0, z, 8, **_schedule(gen)).numpy())
    np.testing.assert_allclose(gen.sample_alpha(z, num_steps=8, guidance=1.0), alone, rtol=1e-6, atol=1e-9)
    assert not np.allclose(gen.sample_alpha(z, num_steps=8), alone)
    # inversion uses the same denoiser as sampling, so the round trip closes at the run's weight too
    a = gen.sample_alpha(z, num_steps=32)
    back = gen.sample_alpha(gen.invert_alpha(a, num_steps=32).float(), num_steps=32)
    assert np.abs(back - a).max() < 0.05 * np.abs(a).max()


def test_the_guide_is_preconditioned_with_the_data_sigma(art, guided_run):
    """σ_data of both networks (and their EMAs) is the std of the training α̂, computed here from the
    artifact's features (min–max to [-3, 3], torch's n − 1 std), in the module and the generator."""
    from spodify.training.module import load_module

    x = art.features[:, :12]
    y = 6 * (x - x.min(0)) / (x.max(0) - x.min(0)) - 3
    want = float(y.astype(np.float32).astype(np.float64).std(ddof=1))
    ckpt = guided_run / "checkpoints" / "last.ckpt"
    gen = Generator.from_checkpoint(ckpt, device="cpu")
    module = load_module(ckpt)
    for name, net in (("gen.net", gen.net), ("gen.guide", gen.guide), ("net", module.net), ("net_ema", module.net_ema),
                      ("guide", module.guide), ("guide_ema", module.guide_ema)):
        assert float(net.sigma_data) == pytest.approx(want, rel=1e-6), name


def test_the_guidance_interval_comes_from_the_run_and_can_be_overridden(guided_run):
    gen = Generator.from_checkpoint(guided_run / "checkpoints" / "last.ckpt", device="cpu")
    assert gen.guidance_interval == (0.0, 1.0)  # the schema's default (GuideConfig): σ ≤ 1
    z = torch.randn(4, gen.d, generator=torch.Generator().manual_seed(0))
    default = gen.sample_alpha(z, num_steps=8)
    gen.set_guidance(None, [0.0, 0.5])
    assert gen.guidance == 2.0 and gen.guidance_interval == (0.0, 0.5)
    expected = _reference_sample(gen.net, gen.guide, 2.0, 0.0, 0.5, z, 8, **_schedule(gen))
    low = gen.sample_alpha(z, num_steps=8)
    np.testing.assert_allclose(low, gen.normalizer.denormalize(expected.numpy()), rtol=1e-6, atol=1e-9)
    assert not np.allclose(low, default)
    with pytest.raises(ValueError, match="interval"):
        gen.set_guidance(None, [1.0, 0.5])


def test_guidance_without_a_guide_fails_clearly(art, tmp_path):
    train(tiny_cfg(art.root, **{"trainer.max_steps": 10, "guide.enabled": False}), run_dir=tmp_path)
    gen = Generator.from_checkpoint(tmp_path / "checkpoints" / "last.ckpt", device="cpu")
    assert gen.guide is None and gen.guidance == 1.0
    with pytest.raises(ValueError, match="guide.enabled"):
        gen.set_guidance(2.0)
    gen.set_guidance(1.0)  # the main network alone is always allowed


def test_resume_restores_the_guide_exactly(art, tmp_path):
    """A resumed run starts from the saved guide: weights, EMA and AdamW moments, and goes on counting."""
    import lightning.pytorch as pl

    from spodify.training.run import build, resolve_ckpt_path

    over = {"trainer.val_check_interval": 1000, **GUIDE}
    train(tiny_cfg(art.root, **{"trainer.max_steps": 40, **over}), run_dir=tmp_path)
    saved = _state(tmp_path)
    assert saved["guide_optimizer"]["state"][0]["step"].item() == 40

    dm, module, trainer = build(tiny_cfg(art.root, **{"trainer.max_steps": 60, "ckpt_path": "last", **over}), tmp_path)
    seen = {}

    class FirstStep(pl.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            if not seen:
                seen["guide"] = {k: v.detach().clone() for k, v in pl_module.state_dict().items() if k.startswith(("guide.", "guide_ema."))}
                seen["opt"] = copy.deepcopy(pl_module.guide_optimizer.state_dict())  # state_dict() holds the live tensors

    trainer.callbacks.append(FirstStep())
    trainer.fit(module, datamodule=dm, ckpt_path=resolve_ckpt_path("last", tmp_path))
    for k, v in seen["guide"].items():
        torch.testing.assert_close(v, saved["state_dict"][k], rtol=0, atol=0, msg=k)
    for i, st in saved["guide_optimizer"]["state"].items():
        torch.testing.assert_close(seen["opt"]["state"][i]["exp_avg"], st["exp_avg"], rtol=0, atol=0)
    assert _state(tmp_path)["guide_optimizer"]["state"][0]["step"].item() == 60


def test_a_guide_trained_for_part_of_the_run_is_the_shorter_runs_guide(art, tmp_path):
    """guide.train_steps = 20 in a 40-step run leaves the guide, its EMA and its AdamW exactly as a
    20-step run left them (the first 20 steps draw the same batches and noise); the main network
    trains on to step 40; the guide's loss is logged only while it trains; and a run resumed after
    the freeze keeps the guide frozen."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    over = {"trainer.val_check_interval": 1000, **GUIDE}
    short, part, resumed = (tmp_path / n for n in ("short", "part", "resumed"))
    train(tiny_cfg(art.root, **{"trainer.max_steps": 20, **over}), run_dir=short)
    train(tiny_cfg(art.root, **{"trainer.max_steps": 40, "guide.train_steps": 20, **over}), run_dir=part)
    a, b = _state(short), _state(part)
    guide_keys = [k for k in a["state_dict"] if k.startswith(("guide.", "guide_ema."))]
    assert guide_keys
    for k in guide_keys:
        torch.testing.assert_close(b["state_dict"][k], a["state_dict"][k], rtol=0, atol=0, msg=k)
    assert b["guide_optimizer"]["state"][0]["step"].item() == 20 and b["global_step"] == 40
    assert not torch.equal(b["state_dict"]["net_ema.model.out.weight"], a["state_dict"]["net_ema.model.out.weight"])

    ea = EventAccumulator(str(part / "tensorboard"))
    ea.Reload()
    assert [e.step for e in ea.Scalars("train/guide_loss")] == [10, 20]
    assert max(e.step for e in ea.Scalars("train/loss")) == 40

    train(tiny_cfg(art.root, **{"trainer.max_steps": 30, "guide.train_steps": 20, **over}), run_dir=resumed)
    train(tiny_cfg(art.root, **{"trainer.max_steps": 40, "guide.train_steps": 20, "ckpt_path": "last", **over}), run_dir=resumed)
    c = _state(resumed)
    assert c["global_step"] == 40
    for k in guide_keys:
        torch.testing.assert_close(c["state_dict"][k], a["state_dict"][k], rtol=0, atol=0, msg=k)


def test_the_guide_config_is_checked_at_start_up(art, tmp_path):
    from spodify.validation import ConfigError, validate_config

    with pytest.raises(ConfigError, match="guide.weight"):
        validate_config(tiny_cfg(art.root, **{"guide.weight": -1.0}), "train")
    with pytest.raises(ConfigError, match="guide.model.width"):
        validate_config(tiny_cfg(art.root, **{"guide.enabled": True, "guide.model.width": 0}), "train")
    with pytest.raises(ConfigError, match="weaker guide"):  # e.g. model=mlp_small with the default guide
        validate_config(tiny_cfg(art.root, **{"guide.enabled": True, "guide.model.width": 64, "guide.model.depth": 2}), "train")
    with pytest.raises(ConfigError, match="guide.sigma_lo"):
        validate_config(tiny_cfg(art.root, **{"guide.sigma_lo": 2.0, "guide.sigma_hi": 1.0}), "train")
    with pytest.raises(ConfigError, match="guide.train_steps"):
        validate_config(tiny_cfg(art.root, **{"guide.enabled": True, "guide.train_steps": 0}), "train")


def test_the_guide_steps_with_the_main_optimizer_under_accumulation(art, tmp_path):
    train(tiny_cfg(art.root, **{"trainer.max_steps": 10, "trainer.accumulate_grad_batches": 2, "trainer.val_check_interval": 1000,
                                **GUIDE}), run_dir=tmp_path)
    ckpt = _state(tmp_path)
    assert ckpt["global_step"] == 10 and ckpt["guide_optimizer"]["state"][0]["step"].item() == 10


def test_generate_py_takes_a_guidance_override(guided_run, tmp_path, monkeypatch):
    """generate.py guidance=w samples at w (null: the run's), recorded in generation.json. (The
    synthetic artifact has no encoder to decode with: the meshes are left out, the α kept.)"""
    from omegaconf import OmegaConf

    import spodify.pipeline.generate as G
    from spodify.config import GenerateConfig
    from spodify.pipeline.generate import run_generate

    def keep_alpha(alpha, artifact, out_dir, result, *args, **kwargs):
        np.save(out_dir / "alpha.npy", alpha)
        (out_dir / "generation.json").write_text(json.dumps(result))
        return result

    monkeypatch.setattr(G, "write_samples", keep_alpha)

    cfg = OmegaConf.structured(GenerateConfig)
    cfg.merge_with({"run_dir": str(guided_run), "num_samples": 2, "gallery_max": 0, "progress": False, "device": "cpu",
                    "sampler": {"num_steps": 4}})
    for w, sub in ((None, "run"), (1.0, "off"), (3.0, "strong")):
        cfg.guidance, cfg.out_dir = w, str(tmp_path / sub)
        out = run_generate(cfg)
        assert json.loads((out / "generation.json").read_text())["guidance"] == (2.0 if w is None else w)
    a, b = (np.load(tmp_path / s / "alpha.npy") for s in ("off", "strong"))
    assert not np.allclose(a, b)
