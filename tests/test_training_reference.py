"""Lightning's training equals the method written out as a plain loop, bit for bit (CPU, one thread).

The loop below is the whole training step with nothing of SpoDifyModule in it: the network and the
optimizer and schedule partials from the same config (`instantiate_parts`), the same on-device
batches, EDM's loss, AdamW, the warm-up/decay factor and the power EMA recursion. Any refactor of
the module (its EMA, log sums, schedule, guide) that changes what training computes fails here.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path

import lightning.pytorch as pl
import torch
from omegaconf import OmegaConf

from spodify.config import TrainConfig
from spodify.diffusion.edm import EDMPrecond
from spodify.diffusion.loss import SpoDifyLoss
from spodify.testing import make_synthetic_artifact
from spodify.training.module import instantiate_parts
from spodify.training.run import datamodule_of, train

warnings.filterwarnings("ignore", message=".*(LeafSpec|smaller than the logging interval|weights_only).*")
STEPS, WARMUP, DECAY, GAMMA = 24, 5, 8, 2.0


def _cfg(artifact_dir: Path):
    cfg = OmegaConf.structured(TrainConfig)
    cfg.artifact_dir, cfg.d, cfg.batch_size, cfg.seed = str(artifact_dir), 8, 16, 5
    cfg.model = OmegaConf.merge(cfg.model, {"width": 32, "depth": 2, "emb_dim": 16})
    cfg.guide.enabled = False  # the guide's own loop is tests/test_autoguidance.py's
    cfg.optim.lr, cfg.optim.grad_clip, cfg.optim.fused = 3e-3, 0.0, False
    cfg.scheduler.warmup_steps, cfg.scheduler.decay_steps = WARMUP, DECAY
    cfg.ema.gamma = GAMMA
    cfg.monitor.log_every_n_steps, cfg.monitor.preview_every_n_steps = 6, 0
    cfg.num_threads = 1
    cfg.trainer.merge_with(
        {
            "max_steps": STEPS,
            "val_check_interval": 1000,
            "limit_val_batches": 0,
            "accelerator": "cpu",
            "enable_progress_bar": False,
            "enable_checkpointing": True,
        }
    )
    return cfg


def _plain_loop(cfg) -> tuple[dict, dict, list[float]]:
    """(net, net_ema) state dicts and the per-step losses of the method as a loop, from the same seed."""
    pl.seed_everything(cfg.seed, workers=True, verbose=False)
    dm = datamodule_of(cfg)
    parts = instantiate_parts(cfg)
    net = EDMPrecond(parts.net, sigma_data=1.0)
    dm.setup("fit")
    net.sigma_data.fill_(float(dm.sigma_data))
    ema = copy.deepcopy(net).requires_grad_(False)
    opt = torch.optim.AdamW(
        net.parameters(), lr=cfg.optim.lr, betas=tuple(cfg.optim.betas), weight_decay=cfg.optim.weight_decay
    )
    base_lr = float(cfg.optim.lr)
    n = dm.normalizer
    loss_fn = SpoDifyLoss(
        float(cfg.loss["lambda"]),
        torch.as_tensor(n.alpha_min, dtype=torch.float32),
        torch.as_tensor(n.scale, dtype=torch.float32),
        cfg.loss.P_mean,
        cfg.loss.P_std,
        cfg.loss.basis_mode,
    )
    losses = []
    batches = iter(dm.train_dataloader())
    for step in range(STEPS):
        warm = min(1.0, (step + 1) / WARMUP)
        decay = min(1.0, max(0.0, (STEPS - step) / DECAY))
        for g in opt.param_groups:
            g["lr"] = base_lr * (warm * decay)
        y = next(batches)
        y = y[0] if isinstance(y, (list, tuple)) else y
        loss = loss_fn(net, y).loss.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        t = step + 1  # θ_ema ← β θ_ema + (1 − β) θ_t with β = ((t − 1)/t)^(γ+1)
        beta = 0.0 if t <= 1 else ((t - 1) / t) ** (GAMMA + 1.0)
        with torch.no_grad():
            for p_ema, p in zip(ema.parameters(), net.parameters()):
                p_ema.lerp_(p, 1.0 - beta)
    return net.state_dict(), ema.state_dict(), losses


class _Losses(pl.Callback):
    def __init__(self) -> None:
        self.losses: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.losses.append(float(outputs["loss"]))


def test_lightning_training_is_the_plain_loop(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    art = make_synthetic_artifact(tmp_path / "art", n_fit=48, n_heldout=8, coeff_shape=(8, 8, 8), seed=2)
    cfg = _cfg(art.root)
    net_ref, ema_ref, losses_ref = _plain_loop(cfg)

    from spodify.training import run

    record = _Losses()
    callbacks_of = run.callbacks_of
    monkeypatch.setattr(run, "callbacks_of", lambda *a, **k: callbacks_of(*a, **k) + [record])
    train(cfg, run_dir=tmp_path / "run")
    state = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)[
        "state_dict"
    ]
    assert record.losses == losses_ref  # every step's loss, to the bit
    for prefix, ref in (("net.", net_ref), ("net_ema.", ema_ref)):
        got = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        assert got.keys() == ref.keys()
        for k in ref:
            assert torch.equal(got[k], ref[k]), f"{prefix}{k} differs from the plain loop"
