"""Exact resume: a run killed with SIGKILL and resumed with ckpt_path=last ends bit for bit where an
uninterrupted run ends (CPU): parameters, both EMA networks (main and guide), the logged loss curve.

Three real training processes (tests/_train_driver.py) on a tiny synthetic artifact: the
uninterrupted run; a run paused after optimiser step KILL_AT (past the periodic checkpoint of step
CHECKPOINT_EVERY · k, not on it) and killed with SIGKILL there; its resumption in the same run
directory with ckpt_path=last. The resumed run has to redo the steps after its checkpoint with the
same noise and batches, and its checkpoint has to hold the EMA of its own step.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from spodify.testing import make_synthetic_artifact

DRIVER = Path(__file__).resolve().with_name("_train_driver.py")
MAX_STEPS, CHECKPOINT_EVERY, KILL_AT, LOG_EVERY = 240, 80, 200, 10


def _overrides(artifact_dir: Path) -> list[str]:
    return [
        f"artifact_dir={artifact_dir}", "d=8", "batch_size=16", "seed=3", "num_threads=1",
        "model.width=32", "model.depth=2", "model.emb_dim=16",
        "guide.enabled=true", "guide.model.width=16", "guide.model.depth=1", "guide.model.emb_dim=16",
        f"trainer.max_steps={MAX_STEPS}", "trainer.val_check_interval=60", "trainer.accelerator=cpu",
        "trainer.enable_progress_bar=false", f"checkpoint_every_n_steps={CHECKPOINT_EVERY}", "keep_checkpoints=true",
        f"monitor.log_every_n_steps={LOG_EVERY}", "monitor.preview_every_n_steps=0",
        "ema.gamma=null", "ema.decay=0.9",  # the exponential profile: a skipped or repeated update shows at once
    ]


def _start(run_dir: Path, pause_at: int, overrides: list[str]) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    return subprocess.Popen([sys.executable, str(DRIVER), str(run_dir), str(pause_at), *overrides], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _finish(proc: subprocess.Popen, timeout: float = 120) -> None:
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out[-4000:]


def _loss_curve(run_dir: Path) -> dict[int, float]:
    """train/loss by step from every TensorBoard event file of a run (a later file wins a step)."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    curve: dict[int, float] = {}
    for f in sorted((run_dir / "tensorboard").glob("events.out.tfevents.*"), key=lambda p: p.stat().st_mtime):
        for ev in EventFileLoader(str(f)).Load():
            for v in ev.summary.value:
                if v.tag == "train/loss":
                    curve[int(ev.step)] = float(v.tensor.float_val[0]) if v.HasField("tensor") else float(v.simple_value)
    return curve


def _state(run_dir: Path) -> dict[str, torch.Tensor]:
    return torch.load(run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)["state_dict"]


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], prefix: str) -> float:
    keys = [k for k in a if k.startswith(prefix)]
    assert keys and set(keys) == {k for k in b if k.startswith(prefix)}
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in keys)


@pytest.mark.slow
def test_kill_and_resume_is_bit_exact(tmp_path):
    art = make_synthetic_artifact(tmp_path / "art", n_fit=40, n_heldout=6, coeff_shape=(4, 4, 4))
    over = _overrides(art.root)
    full, cut = tmp_path / "full", tmp_path / "cut"

    uninterrupted = _start(full, -1, over)
    killed = _start(cut, KILL_AT, over)
    deadline = time.monotonic() + 120
    while not (cut / "paused").exists():
        assert killed.poll() is None, killed.communicate()[0][-4000:]
        assert time.monotonic() < deadline, "the run to kill never reached its step"
        time.sleep(0.05)
    periodic = cut / "checkpoints" / f"step_{KILL_AT // CHECKPOINT_EVERY * CHECKPOINT_EVERY:06d}.ckpt"
    assert periodic.exists() and (cut / "checkpoints" / "last.ckpt").exists()
    os.kill(killed.pid, signal.SIGKILL)
    killed.wait(timeout=30)
    assert killed.returncode == -signal.SIGKILL
    assert torch.load(cut / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)["global_step"] < KILL_AT
    _finish(uninterrupted)
    _finish(_start(cut, -1, over + ["ckpt_path=last"]))

    a, b = _state(full), _state(cut)
    diffs = {p: _max_diff(a, b, p) for p in ("net.", "net_ema.", "guide.", "guide_ema.")}
    curve_full, curve_cut = _loss_curve(full), _loss_curve(cut)
    resumed_steps = [s for s in curve_full if s > KILL_AT // CHECKPOINT_EVERY * CHECKPOINT_EVERY]
    loss_diff = max(abs(curve_full[s] - curve_cut[s]) for s in resumed_steps)
    print(f"\n[resume] max |Δ| after kill at step {KILL_AT} and resume: {diffs}; loss curve over steps "
          f"{resumed_steps[0]}..{resumed_steps[-1]}: {loss_diff}")
    assert sorted(curve_full) == list(range(LOG_EVERY, MAX_STEPS + 1, LOG_EVERY))
    assert set(resumed_steps) <= set(curve_cut)  # the resumed run logged every interval after its checkpoint
    assert diffs == {p: 0.0 for p in diffs} and loss_diff == 0.0
    assert all(curve_cut[s] == curve_full[s] for s in curve_cut)  # and whatever the killed run flushed too


@pytest.mark.slow
def test_a_periodic_checkpoint_holds_the_ema_of_its_own_step(tmp_path):
    """step_NNNNNN.ckpt of step t, written while the run goes on, holds the same EMA networks as the
    checkpoint a run that stops at step t writes after fit: the EMA update of step t came first."""
    art = make_synthetic_artifact(tmp_path / "art", n_fit=40, n_heldout=6, coeff_shape=(4, 4, 4))
    base = [o for o in _overrides(art.root) if not o.startswith("trainer.max_steps")]
    on, stop = tmp_path / "on", tmp_path / "stop"
    runs = [_start(on, -1, base + [f"trainer.max_steps={CHECKPOINT_EVERY + 1}"]),
            _start(stop, -1, base + [f"trainer.max_steps={CHECKPOINT_EVERY}"])]
    for proc in runs:
        _finish(proc)
    snap = torch.load(on / "checkpoints" / f"step_{CHECKPOINT_EVERY:06d}.ckpt", map_location="cpu", weights_only=True)
    assert snap["global_step"] == CHECKPOINT_EVERY
    final = _state(stop)
    for prefix in ("net.", "net_ema.", "guide_ema."):
        assert _max_diff(snap["state_dict"], final, prefix) == 0.0, prefix
