"""A fixed-seed fingerprint of a short training run, to compare two commits bit for bit.

    python scripts/training_fingerprint.py OUT.json [OVERRIDE ...]

Trains model=mlp_small with its guide (a smaller one) for 50 steps on a synthetic artifact
(`spodify.testing.make_synthetic_artifact`, fixed seed), one torch thread, on the CPU, and writes
OUT.json: every step's training loss (what training_step returned) and learning rate, the logged
train/* means, a hash of the final weights (net, net_ema, guide, guide_ema), and α sampled from the
checkpoint (`Generator.from_checkpoint`, fixed latents, 8 Heun steps). Floats are written with
`float.hex`, so equal files mean equal bits. The default schedule has a warm-up and a decay;
OVERRIDE arguments (Hydra syntax) are added after the defaults, e.g. to name the schedule's keys
where they differ between the commits compared.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

import lightning.pytorch as pl
import torch
from hydra import compose, initialize_config_dir

from spodify.diffusion.generator import Generator
from spodify.entry import register_configs
from spodify.testing import make_synthetic_artifact
from spodify.training import run

ROOT = Path(__file__).resolve().parents[1]
STEPS = 50
OVERRIDES = [
    "model=mlp_small",
    "d=16",
    "batch_size=16",
    "seed=7",
    "num_threads=1",
    "guide.enabled=true",
    "guide.model.width=32",
    "guide.model.depth=1",
    "guide.model.emb_dim=16",
    f"trainer.max_steps={STEPS}",
    "trainer.val_check_interval=25",
    "trainer.accelerator=cpu",
    "trainer.enable_progress_bar=false",
    f"checkpoint_every_n_steps={STEPS}",
    "monitor.log_every_n_steps=5",
    "monitor.preview_every_n_steps=0",
]
SCHEDULE = ["scheduler.warmup_steps=10", "scheduler.decay_steps=20"]


class Record(pl.Callback):
    """Each optimiser step's loss (training_step's return value) and learning rate."""

    def __init__(self) -> None:
        self.loss: list[str] = []
        self.lr: list[str] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.loss.append(float(outputs["loss"]).hex())
        self.lr.append(float(trainer.optimizers[0].param_groups[0]["lr"]).hex())


class Metrics(pl.loggers.logger.Logger):
    """Keeps what the module logs (train/*, val/*) in memory."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, dict[str, str]]] = []

    @property
    def name(self) -> str:
        return "memory"

    @property
    def version(self) -> str:
        return "0"

    def log_hyperparams(self, params, *args, **kwargs) -> None:
        pass

    def log_metrics(self, metrics, step=None) -> None:
        keep = {
            k: float(v).hex()
            for k, v in sorted(metrics.items())
            if k.startswith(("train/", "val/")) and k != "train/it_per_s"
        }
        if keep:
            self.rows.append((int(step), keep))


def weights_hash(state: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for k in sorted(state):
        h.update(k.encode())
        h.update(state[k].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def main(out: str, extra: list[str]) -> None:
    torch.set_num_threads(1)
    register_configs()
    record, metrics = Record(), Metrics()
    with tempfile.TemporaryDirectory() as tmp:
        art = make_synthetic_artifact(Path(tmp) / "art", n_fit=64, n_heldout=8, coeff_shape=(8, 8, 8), seed=0)
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
            cfg = compose("train", overrides=[f"artifact_dir={art.root}", *OVERRIDES, *(extra or SCHEDULE)])
        callbacks_of = run.callbacks_of
        run.callbacks_of = lambda *a, **k: callbacks_of(*a, **k) + [record]
        build = run.build

        def build_with_memory_logger(cfg, run_dir, logger=True):
            dm, module, trainer = build(cfg, run_dir, logger=False)
            trainer.logger = metrics
            return dm, module, trainer

        run.build = build_with_memory_logger
        run.train(cfg, Path(tmp) / "run")
        ckpt = torch.load(Path(tmp) / "run" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
        gen = Generator.from_checkpoint(str(Path(tmp) / "run" / "checkpoints" / "last.ckpt"), device="cpu")
        latents = torch.randn(4, gen.d, generator=torch.Generator().manual_seed(11))
        alpha = gen.sample_alpha(latents, num_steps=8)
    result = {
        "loss": record.loss,
        "lr": record.lr,
        "logged": metrics.rows,
        "weights": weights_hash(ckpt["state_dict"]),
        "alpha": [float(v).hex() for v in alpha.ravel()],
    }
    Path(out).write_text(json.dumps(result, indent=1) + "\n")
    print(
        f"{out}: {len(record.loss)} steps, weights {result['weights']}, last loss {float.fromhex(record.loss[-1]):.6f}"
    )


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
