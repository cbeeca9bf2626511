"""DataModule, LightningModule, checkpoints and resume on tiny synthetic artifacts (CPU, one thread)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from spodify.config import TrainConfig
from spodify.diffusion.loss import SpoDifyLoss
from spodify.testing import make_synthetic_artifact
from spodify.training.datamodule import DeviceBatches, SpectralDataModule
from spodify.training.run import build, resolve_ckpt_path, train

torch.set_num_threads(1)
warnings.filterwarnings("ignore", message=".*(LeafSpec|smaller than the logging interval|weights_only).*")


def tiny_cfg(artifact_dir: Path, **over) -> OmegaConf:
    cfg = OmegaConf.structured(TrainConfig)
    cfg.artifact_dir = str(artifact_dir)
    cfg.d = 12
    cfg.batch_size = 16
    cfg.model = OmegaConf.merge(cfg.model, {"width": 64, "depth": 2, "emb_dim": 32})
    cfg.guide.enabled = False  # tests/test_autoguidance.py trains with a guide
    cfg.optim.lr = 2e-3
    cfg.monitor.log_every_n_steps = 10
    cfg.monitor.preview_every_n_steps = 0
    cfg.trainer.merge_with({"max_steps": 60, "val_check_interval": 30, "accelerator": "cpu", "enable_progress_bar": False})
    for k, v in over.items():
        OmegaConf.update(cfg, k, v, merge=False)
    return cfg


@pytest.fixture(scope="module")
def art(tmp_path_factory):
    return make_synthetic_artifact(tmp_path_factory.mktemp("art") / "a", n_fit=48, n_heldout=8, coeff_shape=(8, 8, 8))


@pytest.fixture(scope="module")
def other_art(tmp_path_factory):
    return make_synthetic_artifact(tmp_path_factory.mktemp("art") / "b", n_fit=48, n_heldout=8, coeff_shape=(8, 8, 8), seed=1)


def test_datamodule_normalises_with_training_stats(art):
    dm = SpectralDataModule(d=12, batch_size=16, artifact_dir=art.root)
    dm.setup("fit")
    y = dm.train_alpha
    assert y.shape == (48, 12) and y.dtype == torch.float32
    torch.testing.assert_close(y.min(0).values, torch.full((12,), -3.0))
    torch.testing.assert_close(y.max(0).values, torch.full((12,), 3.0))
    expected_val = 6 * (art.rows("validation", 12)[0] - dm.normalizer.alpha_min) / (dm.normalizer.alpha_max - dm.normalizer.alpha_min) - 3
    np.testing.assert_allclose(dm.val_alpha.numpy(), expected_val, rtol=1e-5, atol=1e-5)
    assert dm.sigma_data == pytest.approx(float(y.double().std()))
    assert dm.num_coefficients == 512
    with pytest.raises(ValueError, match="exceeds the rank 48"):
        SpectralDataModule(d=49, artifact_dir=art.root).setup("fit")


def test_device_batches_cover_each_epoch():
    data = torch.arange(50, dtype=torch.float32)[:, None]
    b = DeviceBatches(data, batch_size=16, seed=3)
    assert len(b) == 3  # drop_last
    b.set_epoch(5)
    e5 = torch.cat(list(b)).flatten()
    assert e5.unique().numel() == 48
    b.set_epoch(5)
    torch.testing.assert_close(torch.cat(list(b)).flatten(), e5)  # reproducible per epoch
    b.set_epoch(6)
    assert not torch.equal(torch.cat(list(b)).flatten(), e5)
    # Mid-epoch resume: the next batches of the same permutations.
    b.set_epoch(5)
    it = iter(b)
    first = next(it)
    resumed = DeviceBatches(data, batch_size=16, seed=3)
    resumed.load_state_dict(b.state_dict())
    resumed.set_epoch(5)
    torch.testing.assert_close(torch.cat([first, *resumed]).flatten(), e5)
    # Small data sets: one epoch spans several passes (Lightning's per-epoch cost), each a permutation.
    multi = DeviceBatches(data, batch_size=16, seed=3, min_batches=7)
    assert multi.passes == 3 and len(multi) == 9
    rows = torch.cat(list(multi)).flatten()
    assert all(rows[48 * p : 48 * (p + 1)].unique().numel() == 48 for p in range(3))
    small = DeviceBatches(data[:5], batch_size=16)
    assert len(small) == 1 and next(iter(small)).shape == (5, 1)  # fewer rows than a batch: one short batch
    val = DeviceBatches(data, batch_size=16, shuffle=False, drop_last=False)
    torch.testing.assert_close(torch.cat(list(val)), data)


def test_dataloader_path_matches(art):
    """The DataLoader path serves the same normalised rows as the on-device path: one epoch of each
    is the 48 training rows (drop_last: 3 batches of 16), each row min-max normalised with the
    statistics computed here from the artifact's features."""
    feats = art.features[:, :12]
    lo, hi = feats.min(0), feats.max(0)
    want = np.sort((6 * (feats - lo) / (hi - lo) - 3).astype(np.float32), axis=0)
    for on_device in (False, True):
        dm = SpectralDataModule(d=12, batch_size=16, artifact_dir=art.root, on_device=on_device)
        dm.setup("fit")
        batches = [b[0] if isinstance(b, (list, tuple)) else b for b in dm.train_dataloader()][:3]
        assert [tuple(b.shape) for b in batches] == [(16, 12)] * 3
        epoch = torch.cat(batches).numpy()
        assert len({r.tobytes() for r in epoch}) == 48  # every row once
        np.testing.assert_allclose(np.sort(epoch, axis=0), want, rtol=1e-5, atol=1e-5)


def _det_loss(net, y, loss: SpoDifyLoss) -> float:
    with torch.no_grad():
        return loss(net, y.repeat(20, 1), generator=torch.Generator().manual_seed(0)).loss.mean().item()


@pytest.fixture(scope="module")
def trained(art, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    cfg = tiny_cfg(art.root, **{"trainer.max_steps": 1000, "trainer.val_check_interval": 500})
    dm, module, trainer = build(cfg, run_dir)
    dm.setup("fit")
    module.set_data_stats(dm.normalizer, dm.sigma_data, {"m": dm.num_coefficients})
    loss = module._loss_fn()
    before = _det_loss(module.net, dm.train_alpha, loss)
    result = train(cfg, run_dir=run_dir)
    return {"run_dir": run_dir, "result": result, "before": before, "dm": dm, "cfg": cfg}


def test_short_training_decreases_loss(trained):
    from spodify.training.module import load_module

    module = load_module(trained["run_dir"] / "checkpoints" / "last.ckpt")
    loss = module._loss_fn()
    after = _det_loss(module.net, trained["dm"].train_alpha, loss)
    assert after < 0.9 * trained["before"], (trained["before"], after)


def test_run_json_and_logs(trained):
    run_dir, res = trained["run_dir"], trained["result"]
    on_disk = json.loads((run_dir / "run.json").read_text())
    assert on_disk == json.loads(json.dumps(res))
    for key in ("d", "lambda", "limiter", "num_parameters", "global_step", "wall_time_s", "train_time_s", "it_per_s", "peak_memory",
                "artifact_dir", "artifact_hash", "checkpoint"):
        assert key in res, key
    assert res["global_step"] == 1000 and res["d"] == 12 and res["lambda"] == 0.3 and res["limiter"] == "tanh"
    assert res["it_per_s"] > 0 and res["peak_memory"]["cpu_max_rss_mb"] > 0
    assert Path(res["checkpoint"]).is_file()

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run_dir / "tensorboard"))
    ea.Reload()
    tags = ea.Tags()["scalars"]
    for tag in ("train/loss", "train/loss_alpha", "train/loss_basis", "train/grad_norm", "val/loss", "lr-AdamW"):
        assert tag in tags, (tag, tags)
    assert sum(t.startswith("train_loss_by_sigma/") for t in tags) == 6
    steps = [e.step for e in ea.Scalars("train/loss")]
    assert steps[:3] == [10, 20, 30]  # aggregated every monitor.log_every_n_steps, not every step


def test_checkpoint_contents_and_ema(trained):
    from spodify.pipeline.generate import load_model
    from spodify.training.module import load_module

    ckpt_path = trained["run_dir"] / "checkpoints" / "last.ckpt"
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    info = ckpt["spodify"]
    dm = trained["dm"]
    assert info["alpha_min"] == dm.normalizer.alpha_min.tolist()  # exact, float64
    assert info["alpha_max"] == dm.normalizer.alpha_max.tolist()
    assert info["sigma_data"] == dm.sigma_data and info["d"] == 12 and info["m"] == 512
    assert info["artifact_hash"] == dm.artifact.content_hash and info["config"]["d"] == 12
    assert not any(k.startswith("V") for k in ckpt["state_dict"])  # no basis in the checkpoint

    gen, artifact = load_model(ckpt_path, device="cpu")  # torch only: no LightningModule is built
    np.testing.assert_array_equal(gen.normalizer.alpha_min, dm.normalizer.alpha_min)
    np.testing.assert_array_equal(gen.normalizer.alpha_max, dm.normalizer.alpha_max)
    assert gen.sigma_data == pytest.approx(dm.sigma_data) and gen.d == 12
    # The sampling network is the EMA, and it differs from the raw weights.
    ema_w = ckpt["state_dict"]["net_ema.model.out.weight"]
    torch.testing.assert_close(gen.net.model.out.weight, ema_w)
    assert not torch.allclose(ema_w, ckpt["state_dict"]["net.model.out.weight"])
    module = load_module(ckpt_path)
    assert module.denoiser is module.net_ema
    z = torch.randn(3, 12, generator=torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(module.sample_alpha(z, num_steps=8), gen.sample_alpha(z, num_steps=8))  # one code path
    alpha = gen.sample_alpha(torch.randn(3, 12), num_steps=8)
    assert alpha.shape == (3, 12) and np.isfinite(alpha).all()
    assert info["config"]["optim"]["_target_"] == "torch.optim.AdamW" and info["config"]["optim"]["_partial_"] is True


def test_a_checkpoint_from_before_optim_had_a_target_still_loads(trained, tmp_path):
    """Runs saved before `optim._target_` (AdamW built in the module) load into the same module."""
    from spodify.training.module import load_module

    ckpt = torch.load(trained["run_dir"] / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    for cfg in (ckpt["hyper_parameters"]["cfg"], ckpt["spodify"]["config"]):
        del cfg["optim"]["_target_"], cfg["optim"]["_partial_"]
        cfg["trainer"] = {"max_steps": 1000, "accelerator": "cpu"}  # a trainer dict as before TrainerConfig
    old = tmp_path / "old.ckpt"
    torch.save(ckpt, old)
    module = load_module(old)
    new = load_module(trained["run_dir"] / "checkpoints" / "last.ckpt")
    assert all(torch.equal(p, q) for p, q in zip(module.net_ema.parameters(), new.net_ema.parameters()))
    assert type(module.configure_optimizers()) is torch.optim.AdamW


def test_resume_continues_at_saved_step(art, tmp_path):
    cfg = tiny_cfg(art.root, **{"trainer.max_steps": 40})
    train(cfg, run_dir=tmp_path)
    saved = torch.load(tmp_path / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    assert saved["global_step"] == 40
    assert resolve_ckpt_path("last", tmp_path) == str(tmp_path / "checkpoints" / "last.ckpt")
    assert resolve_ckpt_path("last", tmp_path / "elsewhere") is None

    cfg2 = tiny_cfg(art.root, **{"trainer.max_steps": 70, "ckpt_path": "last"})
    dm, module, trainer = build(cfg2, tmp_path)
    seen = {}
    import lightning.pytorch as pl

    class FirstStep(pl.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            if "step" not in seen:
                seen["step"] = trainer.global_step
                seen["ema"] = pl_module.net_ema.model.out.weight.detach().clone()

    trainer.callbacks.append(FirstStep())
    trainer.fit(module, datamodule=dm, ckpt_path=resolve_ckpt_path("last", tmp_path))
    assert seen["step"] == 40 and trainer.global_step == 70
    torch.testing.assert_close(seen["ema"], saved["state_dict"]["net_ema.model.out.weight"])

    last_step = torch.load(tmp_path / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)["global_step"]
    res = train(tiny_cfg(art.root, **{"trainer.max_steps": 100, "ckpt_path": "last"}), run_dir=tmp_path)
    assert res["global_step"] == 100 and res["steps_this_run"] == 100 - last_step and res["resumed_from"]


def test_hash_mismatch_fails_clearly(art, other_art, tmp_path):
    from spodify.pipeline.generate import load_model

    train(tiny_cfg(art.root, **{"trainer.max_steps": 10}), run_dir=tmp_path)
    ckpt = tmp_path / "checkpoints" / "last.ckpt"
    with pytest.raises(ValueError) as e:
        load_model(ckpt, device="cpu", artifact_dir=other_art.root)
    msg = str(e.value)
    assert art.content_hash in msg and other_art.content_hash in msg and str(other_art.root) in msg
    with pytest.raises(ValueError, match=other_art.content_hash):
        train(tiny_cfg(other_art.root, **{"trainer.max_steps": 20, "ckpt_path": str(ckpt)}), run_dir=tmp_path / "b")


def test_materialize_mode_trains_and_matches_closed_form(art, tmp_path):
    cfg = tiny_cfg(art.root, **{"trainer.max_steps": 5, "loss.basis_mode": "materialize"})
    dm, module, trainer = build(cfg, tmp_path)
    trainer.fit(module, datamodule=dm)
    assert module.V is not None and module.V.shape == (512, 12)
    torch.testing.assert_close(module.V, torch.from_numpy(np.array(art.basis(12))))  # read in row blocks, exact
    torch.testing.assert_close(dm.basis_tensor(block_rows=100), module.V)
    y = dm.train_alpha[:16]
    closed = SpoDifyLoss(0.3, module.alpha_min_t, module.scale_t, basis_mode="closed_form")
    mat = SpoDifyLoss(0.3, module.alpha_min_t, module.scale_t, basis_mode="materialize")
    with torch.no_grad():
        a = closed(module.net, y, generator=torch.Generator().manual_seed(0))
        b = mat(module.net, y, V=module.V, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(a.loss_basis, b.loss_basis, rtol=1e-4, atol=1e-9)
    # closed_form never loads the basis
    cfg_c = tiny_cfg(art.root, **{"trainer.max_steps": 2})
    dm_c, module_c, trainer_c = build(cfg_c, tmp_path / "c")
    trainer_c.fit(module_c, datamodule=dm_c)
    assert module_c.V is None


def test_grad_clip_folded_into_fused_adamw_matches_clip_grad_norm():
    from spodify.diffusion.denoiser import MLPDenoiser

    torch.manual_seed(0)
    nets = [MLPDenoiser(8, 16, 1, 8) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    opts = [torch.optim.AdamW(n.parameters(), lr=1e-2, fused=True) for n in nets]
    x, c = torch.randn(4, 8), torch.randn(4)
    for _ in range(3):
        for k, (net, opt) in enumerate(zip(nets, opts)):
            opt.zero_grad()
            (net(x, c) - 10 * x).square().sum().backward()
            grads = [p.grad for p in net.parameters()]
            if k == 0:
                torch.nn.utils.clip_grad_norm_(net.parameters(), 0.5)
            else:  # what SpoDifyModule.configure_gradient_clipping does
                norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
                opt.grad_scale = (norm / 0.5).clamp(min=1.0).float()
            opt.step()
    for a, b in zip(nets[0].parameters(), nets[1].parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_lr_factor_warmup_stable_decay():
    from spodify.training.schedule import lr_factor

    assert [lr_factor(s, 100) for s in (0, 50, 99)] == [1.0, 1.0, 1.0]  # constant by default
    assert lr_factor(0, 100, warmup_steps=4) == pytest.approx(0.25) and lr_factor(3, 100, warmup_steps=4) == 1.0
    # decay over the last 20 of 100 steps: 1 up to step 80, then (100 - step) / 20, 0 at max_steps
    assert lr_factor(79, 100, decay_steps=20) == 1.0 and lr_factor(80, 100, decay_steps=20) == 1.0
    assert lr_factor(90, 100, decay_steps=20) == pytest.approx(0.5) and lr_factor(99, 100, decay_steps=20) == pytest.approx(0.05)
    assert lr_factor(100, 100, decay_steps=20) == 0.0
    assert lr_factor(0, 10, warmup_steps=5, decay_steps=20) == pytest.approx(0.2 * 0.5)  # both multiply


def test_decay_schedule_follows_the_global_step_across_a_resume(art, tmp_path):
    """A run trained at constant LR and resumed with scheduler.decay_steps decays over the last
    steps of the new max_steps (the schedule reads the trainer's step, not its own counter)."""
    import lightning.pytorch as pl

    train(tiny_cfg(art.root, **{"trainer.max_steps": 30}), run_dir=tmp_path)  # constant LR, no scheduler saved
    cfg = tiny_cfg(art.root, **{"trainer.max_steps": 50, "scheduler.decay_steps": 10, "ckpt_path": "last"})
    dm, module, trainer = build(cfg, tmp_path)
    lrs: dict[int, float] = {}

    class LR(pl.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            lrs[trainer.global_step] = trainer.optimizers[0].param_groups[0]["lr"]

    trainer.callbacks.append(LR())
    trainer.fit(module, datamodule=dm, ckpt_path=resolve_ckpt_path("last", tmp_path))
    lr = cfg.optim.lr
    assert sorted(lrs)[0] == 30 and sorted(lrs)[-1] == 49
    for step in range(30, 50):
        assert lrs[step] == pytest.approx(lr * min(1.0, (50 - step) / 10)), step
    assert lrs[49] == pytest.approx(lr * 0.1)


def test_build_takes_the_trainer_keys_from_the_schema(art, tmp_path):
    """lightning.Trainer gets TrainerConfig's values (the one place), trainer.* overrides and extra +trainer keys."""
    from lightning.pytorch.callbacks import ModelSummary
    from omegaconf import open_dict

    from spodify.config import TrainerConfig

    cfg = tiny_cfg(art.root)
    cfg.trainer = OmegaConf.structured(TrainerConfig)  # no override at all
    _, _, trainer = build(cfg, tmp_path, logger=False)
    assert trainer.max_steps == TrainerConfig.max_steps == 40_000 and trainer.val_check_interval == 2000
    assert trainer.log_every_n_steps == cfg.monitor.log_every_n_steps  # the monitor's, unless trainer names one
    assert not any(isinstance(c, ModelSummary) for c in trainer.callbacks)  # enable_model_summary: false
    cfg.trainer.max_steps = 7
    with open_dict(cfg.trainer):
        cfg.trainer.log_every_n_steps = 3  # as +trainer.log_every_n_steps=3
    _, _, trainer = build(cfg, tmp_path, logger=False)
    assert trainer.max_steps == 7 and trainer.log_every_n_steps == 3


@pytest.mark.parametrize("accumulate", [1, 2])
def test_power_ema_in_training_is_the_mean_of_the_iterates(art, tmp_path, accumulate):
    """ema.gamma = 0 in a real run: net_ema (and guide_ema) after T optimiser steps is the plain
    mean of the T iterates, with gradient accumulation too (one update per optimiser step, not per
    micro-batch)."""
    import lightning.pytorch as pl

    cfg = tiny_cfg(art.root, **{"trainer.max_steps": 12, "trainer.val_check_interval": 1000, "ema.gamma": 0.0,
                                "trainer.accumulate_grad_batches": accumulate, "guide.enabled": True,
                                "guide.model.width": 16, "guide.model.depth": 1, "guide.model.emb_dim": 8})
    dm, module, trainer = build(cfg, tmp_path, logger=False)
    seen: dict[int, dict[str, torch.Tensor]] = {}

    class Record(pl.Callback):
        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            if trainer.global_step == 0:  # accumulating the first step: nothing stepped yet
                return
            seen.setdefault(trainer.global_step, {k: v.detach().clone() for k, v in pl_module.state_dict().items()
                                                  if k.startswith(("net.", "guide."))})

    trainer.callbacks.append(Record())
    trainer.fit(module, datamodule=dm)
    assert sorted(seen) == list(range(1, 13))
    state = module.state_dict()
    for prefix in ("net.", "guide."):
        for k in (k for k in seen[12] if k.startswith(prefix)):
            mean = torch.stack([seen[t][k] for t in range(1, 13)]).mean(0)
            torch.testing.assert_close(state[prefix[:-1] + "_ema." + k[len(prefix):]], mean, rtol=1e-5, atol=1e-6, msg=k)


def test_kept_snapshots_average_into_a_power_profile_run(art, tmp_path):
    """keep_checkpoints=true keeps step_NNNNNN.ckpt every checkpoint_every_n_steps; the post-hoc
    average of their EMA networks has the weights (s_i^(γ+1) − s_{i−1}^(γ+1)) / s_n^(γ+1), and the
    averaged run samples like any run (scripts/average_snapshots.py)."""
    import subprocess
    import sys

    from spodify.pipeline.generate import load_model
    from spodify.training.posthoc_ema import snapshot_paths, snapshot_weights, write_averaged_run

    np.testing.assert_allclose(snapshot_weights([5, 10, 15, 20], 0.0), [0.25] * 4)
    np.testing.assert_allclose(snapshot_weights([5, 10, 15, 20], 2.0), np.array([1, 7, 19, 37]) / 64)
    np.testing.assert_allclose(snapshot_weights([3, 10], 1.5).sum(), 1.0)
    with pytest.raises(ValueError, match="increasing"):
        snapshot_weights([10, 5], 2.0)

    run = tmp_path / "run"
    train(tiny_cfg(art.root, **{"trainer.max_steps": 20, "trainer.val_check_interval": 1000, "checkpoint_every_n_steps": 5,
                                "keep_checkpoints": True, "ema.gamma": None, "ema.decay": 0.5, "ema.warmup": False,
                                "guide.enabled": True, "guide.model.width": 16, "guide.model.depth": 1, "guide.model.emb_dim": 8}),
          run_dir=run)
    paths = snapshot_paths(run)
    assert [p.name for p in paths] == [f"step_{s:06d}.ckpt" for s in (5, 10, 15, 20)]
    snaps = [torch.load(p, map_location="cpu", weights_only=False)["state_dict"] for p in paths]
    for gamma in (0.0, 2.0):
        out = write_averaged_run(run, gamma, tmp_path / f"g{gamma}")
        got = torch.load(out / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
        # the weights (s_i^(γ+1) − s_{i−1}^(γ+1)) / s_n^(γ+1), written out here: γ = 0 the plain mean, γ = 2 (1, 7, 19, 37) / 64
        w = [0.25] * 4 if gamma == 0.0 else [1 / 64, 7 / 64, 19 / 64, 37 / 64]
        for ema, raw in (("net_ema.", "net."), ("guide_ema.", "guide.")):  # both EMA networks are averaged
            keys = [k for k in snaps[-1] if k.startswith(ema)]
            assert keys, ema
            for k in keys:
                want = sum(wi * s[k].double() for wi, s in zip(w, snaps)).float()
                torch.testing.assert_close(got["state_dict"][k], want, msg=k)
                torch.testing.assert_close(got["state_dict"][raw + k[len(ema):]], snaps[-1][raw + k[len(ema):]])  # raw: untouched
            assert any(not torch.equal(got["state_dict"][k], snaps[-1][k]) for k in keys)  # the average is not the last snapshot
        assert got["spodify"]["posthoc_ema"]["steps"] == [5, 10, 15, 20]
        assert json.loads((out / "run.json").read_text())["posthoc_ema"]["gamma"] == gamma
    gen, _ = load_model(tmp_path / "g2.0" / "checkpoints" / "last.ckpt", device="cpu")
    assert np.isfinite(gen.sample_alpha(torch.randn(2, 12), num_steps=4)).all()

    plain = tmp_path / "plain"
    train(tiny_cfg(art.root, **{"trainer.max_steps": 5, "trainer.val_check_interval": 1000, "checkpoint_every_n_steps": 5}), run_dir=plain)
    assert sorted(p.name for p in (plain / "checkpoints").iterdir()) == ["last.ckpt"]  # the default keeps only last.ckpt
    script = Path(__file__).resolve().parents[1] / "scripts" / "average_snapshots.py"
    r = subprocess.run([sys.executable, str(script), str(plain), "--gamma", "2"], capture_output=True, text=True)
    assert r.returncode == 2 and "keep_checkpoints=true" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, str(script), str(run), "--gamma", "1", "--out", str(tmp_path / "cli")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "cli" / "gamma_1" / "checkpoints" / "last.ckpt").exists() and "4 snapshots" in r.stdout
