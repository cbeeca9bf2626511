"""Shrinking the data: the presets' selection follows data.num_shapes, and a selection that
cannot be met stops train.py at start-up, before any mesh is encoded (issue 26)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.test_entry_points import run

pytestmark = pytest.mark.slow  # two interpreter starts, one encoding 64 chairs and training

TINY = ["d=16", "encoder.resolution=16", "encoder.workers=0", "encoder.pictures=false", "model=mlp_small",
        "guide.enabled=false", "batch_size=8", "trainer.max_steps=2", "trainer.val_check_interval=2",
        "trainer.enable_progress_bar=false", "monitor.preview_every_n_steps=0", "num_threads=1", "trainer.accelerator=cpu"]


def test_train_on_64_chairs_selects_every_candidate(tmp_path):
    run_dir = tmp_path / "run"
    run("train.py", "data.num_shapes=64", *TINY, f"paths.cache_dir={tmp_path / 'cache'}", f"hydra.run.dir={run_dir}", timeout=600)
    info = json.loads((run_dir / "run.json").read_text())
    assert info["global_step"] == 2
    meta = json.loads((Path(info["artifact_dir"]) / "meta.json").read_text())
    # 64 chairs, 6 validation + 6 test held out (round(0.1 · 64) each): select_n=null selects all 52 candidates
    assert (meta["num_fit"], meta["num_validation"], meta["num_test"], meta["num_projected"]) == (52, 6, 6, 0)


def test_an_impossible_select_n_fails_before_encoding(tmp_path):
    cache = tmp_path / "cache"
    p = run("train.py", "data.num_shapes=64", "data.select_n=1000", *TINY, f"paths.cache_dir={cache}",
            f"hydra.run.dir={tmp_path / 'log'}", ok=False, timeout=120)
    assert p.returncode != 0
    assert ("data.select_n=1000 exceeds the 52 training candidates (64 shapes, data.validation_fraction=0.1 and "
            "data.test_fraction=0.1 hold out 12): set data.select_n <= 52") in p.stderr, p.stderr[-2000:]
    assert not cache.exists()  # no store row, no artifact
