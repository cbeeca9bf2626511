"""Lightning DDP on CPU (gloo): train.py with trainer=ddp trainer.devices=2 against one device.

The DDP run is a real `python train.py` subprocess (Lightning's launcher starts rank 1
as another train.py). Both runs use the same global batch (1 × 32 vs 2 × 16).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from spodify.testing import make_synthetic_artifact
from spodify.training.datamodule import DeviceBatches

ROOT = Path(__file__).resolve().parents[1]
STEPS, LOG_EVERY = 400, 25


def test_device_batches_shard_one_permutation_across_ranks():
    data = torch.arange(50, dtype=torch.float32)[:, None]
    one = DeviceBatches(data, 8, seed=3)
    shards = [DeviceBatches(data, 4, seed=3, rank=r, world_size=2) for r in range(2)]
    assert len(shards[0]) == len(shards[1])  # DDP hangs if ranks disagree on the number of batches
    epochs = [[torch.cat(list(s)).flatten().tolist() for _ in range(2)] for s in shards]
    for e in range(2):
        a, b = epochs[0][e], epochs[1][e]
        assert len(a) == len(b) == 24 and not set(a) & set(b)  # 25 rows each, cut to whole batches, disjoint
        perm = one._order(e, 0).tolist()  # the single-device permutation of that epoch, dealt out in turn
        assert a == [float(i) for i in perm[0::2][:24]] and b == [float(i) for i in perm[1::2][:24]]
    assert epochs[0][0] != epochs[0][1]  # a new permutation every epoch
    with pytest.raises(ValueError, match="rank 2"):
        DeviceBatches(data, 4, rank=2, world_size=2)


def _train(art: Path, run_dir: Path, *extra: str) -> dict:
    cmd = [sys.executable, str(ROOT / "train.py"), f"artifact_dir={art}", "d=12", "model=mlp_small", "model.width=64",
           "model.emb_dim=32", "guide.model.width=16", "guide.model.emb_dim=8", "optim.lr=2e-3", f"trainer.max_steps={STEPS}", "trainer.val_check_interval=200",
           "trainer.accelerator=cpu", "trainer.enable_progress_bar=false", f"monitor.log_every_n_steps={LOG_EVERY}",
           "monitor.preview_every_n_steps=0", "num_threads=1", f"hydra.run.dir={run_dir}", *extra]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads((run_dir / "run.json").read_text())


def _curve(run_dir: Path, tag: str = "train/loss") -> tuple[list[int], np.ndarray]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run_dir / "tensorboard"))
    ea.Reload()
    events = ea.Scalars(tag)
    return [e.step for e in events], np.array([e.value for e in events])


@pytest.mark.slow
def test_ddp_on_two_cpu_processes_matches_one_device(tmp_path):
    art = make_synthetic_artifact(tmp_path / "art", n_fit=64, n_heldout=8, coeff_shape=(8, 8, 8)).root
    one = _train(art, tmp_path / "one", "batch_size=32")
    ddp = _train(art, tmp_path / "ddp", "trainer=ddp", "trainer.devices=2", "batch_size=16")

    assert one["world_size"] == 1 and one["replicas_in_sync"] is None
    assert ddp["world_size"] == 2 and ddp["strategy"] == "DDPStrategy" and ddp["global_batch_size"] == 32
    assert ddp["replicas_in_sync"] is True  # net and EMA bitwise equal on both ranks after training
    assert ddp["global_step"] == one["global_step"] == STEPS
    assert ddp["sigma_data"] == one["sigma_data"]  # the data statistics do not depend on the rank

    steps_1, loss_1 = _curve(tmp_path / "one")
    steps_2, loss_2 = _curve(tmp_path / "ddp")
    assert steps_1 == steps_2 == list(range(LOG_EVERY, STEPS + 1, LOG_EVERY))
    # The same shape. This small synthetic problem falls within a few hundred steps from
    # ≈0.92 to a plateau ≈0.87 of the EDM-weighted loss (most of it irreducible), and one
    # logged value is noisy (±0.02), so the logged curves are compared loosely and the
    # trained networks exactly: one fixed noise draw on the training rows, for both.
    # A DDP bug shows as a level off by the world size (sums not reduced or counted), a
    # network that does not learn (gradients not averaged) or replicas out of sync.
    assert abs(loss_2[0] / loss_1[0] - 1) < 0.1, (loss_1, loss_2)
    assert abs(loss_2[-4:].mean() / loss_1[-4:].mean() - 1) < 0.1, (loss_1, loss_2)
    _, val_1 = _curve(tmp_path / "one", "val/loss")
    _, val_2 = _curve(tmp_path / "ddp", "val/loss")
    assert len(val_1) == len(val_2) == 2 and abs(val_2[-1] / val_1[-1] - 1) < 0.1

    from spodify.training.datamodule import SpectralDataModule
    from spodify.training.module import load_module

    dm = SpectralDataModule(d=12, artifact_dir=art)
    dm.setup("fit")
    after = {}
    for name in ("one", "ddp"):
        module = load_module(tmp_path / name / "checkpoints" / "last.ckpt")
        loss = module._loss_fn()
        with torch.no_grad():
            fixed = lambda net: loss(net, dm.train_alpha.repeat(20, 1), generator=torch.Generator().manual_seed(0)).loss.mean().item()  # noqa: E731
            after[name] = fixed(module.net)
            module.net.model.out.weight.zero_(), module.net.model.out.bias.zero_()  # the zero-initialised output layer
            before = fixed(module.net)
        assert after[name] < 0.97 * before, (name, before, after)
    assert abs(after["ddp"] / after["one"] - 1) < 0.04, after
    # the record quoted in docs/scaling.md (pytest -s shows it)
    print("\nstep | 1 device × 32 | 2 ranks × 16 (DDP, gloo)\n" + "\n".join(
        f"{s} | {a:.3f} | {b:.3f}" for s, a, b in zip(steps_1, loss_1, loss_2) if s % 100 == 0 or s == LOG_EVERY))
    print(f"val/loss at step {STEPS}: {val_1[-1]:.3f} | {val_2[-1]:.3f}; fixed-noise training loss of the trained net: "
          f"{after['one']:.4f} | {after['ddp']:.4f} (zero output layer: {before:.4f}); "
          f"train_time_s {one['train_time_s']:.1f} | {ddp['train_time_s']:.1f}; replicas_in_sync {ddp['replicas_in_sync']}")
