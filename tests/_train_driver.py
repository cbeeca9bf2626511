"""One training process for tests/test_resume.py (a real process, so it can be killed with SIGKILL).

    python tests/_train_driver.py RUN_DIR PAUSE_AT_STEP OVERRIDE...

Composes conf/train.yaml with the overrides and trains into RUN_DIR (`spodify.training.run.train`).
PAUSE_AT_STEP > 0: before optimiser step PAUSE_AT_STEP + 1 the process writes RUN_DIR/paused and
waits, so the test can kill it at a known step; -1: run to the end.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import lightning.pytorch as pl
from hydra import compose, initialize_config_dir

from spodify.entry import register_configs
from spodify.training import run


class PauseAt(pl.Callback):
    """Write `marker` and sleep before the batch of optimiser step `step` + 1 (to be killed there)."""

    def __init__(self, step: int, marker: Path) -> None:
        self.step, self.marker = step, marker

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            self.marker.write_text(str(trainer.global_step))
            time.sleep(600)


def main(argv: list[str]) -> None:
    run_dir, pause_at, overrides = Path(argv[0]), int(argv[1]), argv[2:]
    register_configs()
    conf = Path(__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base=None):
        cfg = compose("train", overrides=overrides)
    if pause_at > 0:
        callbacks_of = run.callbacks_of
        run.callbacks_of = lambda *a, **k: callbacks_of(*a, **k) + [PauseAt(pause_at, run_dir / "paused")]
    run.train(cfg, run_dir)


if __name__ == "__main__":
    main(sys.argv[1:])
