"""Hydra launchers (the `cluster` extra): joblib fans a sweep out locally, the SLURM preset composes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import hydra_plugins.hydra_joblib_launcher  # noqa: F401  (the dev extra installs both launchers)
import hydra_plugins.hydra_submitit_launcher  # noqa: F401
import pytest
from hydra import compose, initialize_config_dir

from spodify.entry import register_configs
from spodify.testing import make_synthetic_artifact

ROOT = Path(__file__).resolve().parents[1]


def _compose(*overrides: str):
    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return compose(config_name="train", overrides=list(overrides), return_hydra_config=True)


def test_joblib_launcher_composes_with_an_experiment():
    cfg = _compose("experiment=ablation_d", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher") and cfg.hydra.launcher.n_jobs == 2
    assert cfg.hydra.sweeper.params.d == "256,512,786,1000"


def test_slurm_preset_composes_with_ddp():
    cfg = _compose("experiment=ablation_d", "hydra/launcher=slurm", "hydra.launcher.partition=gpu",
                   "hydra.launcher.gpus_per_node=4", "hydra.launcher.tasks_per_node=4", "trainer=ddp", "trainer.devices=4")
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher") and launcher.partition == "gpu"
    assert launcher.gpus_per_node == launcher.tasks_per_node == cfg.trainer.devices == 4
    assert cfg.trainer.strategy == "ddp" and launcher.timeout_min == 240
    assert cfg.d == 512 and cfg.loss["lambda"] == 0.3  # the preset touches nothing else


@pytest.mark.slow
def test_joblib_multirun_fans_out(tmp_path):
    art = make_synthetic_artifact(tmp_path / "art", n_fit=32, n_heldout=4, coeff_shape=(4, 4, 4)).root
    sweep = tmp_path / "sweep"
    cmd = [sys.executable, str(ROOT / "train.py"), "-m", "d=4,8", f"artifact_dir={art}", "model=mlp_small", "guide.enabled=false",
           "trainer.max_steps=20", "trainer.val_check_interval=10", "trainer.accelerator=cpu",
           "trainer.enable_progress_bar=false", "monitor.log_every_n_steps=10", "monitor.preview_every_n_steps=0",
           "num_threads=1", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}"]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    runs = {json.loads(p.read_text())["d"]: json.loads(p.read_text()) for p in sweep.glob("*/run.json")}
    assert sorted(runs) == [4, 8] and all(r["global_step"] == 20 for r in runs.values())
    assert len({r["pid"] for r in runs.values()}) == 2  # two joblib worker processes, not one loop
