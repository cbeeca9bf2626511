"""Post-hoc EMA: a run's kept snapshots averaged into another EMA profile after training.

EDM2 (Karras et al. 2024, "Analyzing and improving the training dynamics of diffusion models")
chooses the EMA length after training from stored snapshots. This is the simple form of it:
snapshots at optimiser steps s_1 < … < s_n (`keep_checkpoints=true`), each standing for the
iterates of its interval (s_{i−1}, s_i] (s_0 = 0); the power profile τ^γ (`ema.gamma`,
`spodify.training.ema`) gives interval i the weight

    w_i = (s_i^(γ+1) − s_{i−1}^(γ+1)) / s_n^(γ+1),

and the averaged network is Σ w_i θ_ema(s_i) for the EMA networks (`net_ema`, `guide_ema`).
It is exact where each snapshot's EMA is the mean of its interval and close where the run's own
EMA is short against the spacing (ema.gamma=null with decay 0.999 against snapshots 5000 steps
apart, ~1000 steps against 5000); snapshots of a long EMA (γ = 2, or the default 0.5) are themselves long
averages, so averaging them lengthens the profile further than w says.

    python scripts/average_snapshots.py outputs/train/<run> --gamma 2 4   # → <run>/posthoc/gamma_2/, gamma_4/
    python benchmarks/connectivity.py outputs/train/<run>/posthoc/gamma_2 --guidance 1 3 --guidance-interval 0 1
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from spodify.diffusion.generator import CHECKPOINT_KEY, last_checkpoint, load_checkpoint
from spodify.io import atomic_path, atomic_write_json
from spodify.training.ema import snapshot_weights

EMA_PREFIXES = ("net_ema.", "guide_ema.")

__all__ = ["EMA_PREFIXES", "snapshot_paths", "snapshot_weights", "average_snapshots", "write_averaged_run"]


def snapshot_paths(run_dir: str | Path) -> list[Path]:
    """A run's kept snapshots (checkpoints/step_NNNNNN.ckpt), in step order."""
    folder = last_checkpoint(run_dir).parent
    paths = sorted(folder.glob("step_*.ckpt"))
    if not paths:
        raise FileNotFoundError(f"{folder} has no step_*.ckpt snapshots: train with keep_checkpoints=true "
                                f"(every checkpoint_every_n_steps steps) to average them afterwards")
    return paths


def average_snapshots(paths: Sequence[str | Path], gamma: float) -> dict:
    """The last snapshot's checkpoint with its EMA networks replaced by the γ-profile average of all.

    Every snapshot must come from the same artifact (content hash); its `spodify` entry records
    the snapshots' steps and weights under "posthoc_ema".
    """
    ckpts = [load_checkpoint(p) for p in paths]
    steps = [int(c["global_step"]) for c in ckpts]
    order = np.argsort(steps)
    ckpts, steps, paths = [ckpts[i] for i in order], [steps[i] for i in order], [Path(paths[i]) for i in order]
    hashes = {c[CHECKPOINT_KEY].get("artifact_hash") for c in ckpts}
    if len(hashes) != 1:
        raise ValueError(f"the snapshots {[str(p) for p in paths]} come from different artifacts (hashes {sorted(map(str, hashes))})")
    w = snapshot_weights(steps, gamma)
    out = ckpts[-1]
    keys = [k for k in out["state_dict"] if k.startswith(EMA_PREFIXES)]
    if not keys:
        raise ValueError(f"{paths[-1]} has no EMA network (trained with ema.enabled=false): nothing to average")
    for k in keys:
        acc = torch.zeros_like(out["state_dict"][k], dtype=torch.float64)
        for wi, c in zip(w, ckpts):
            acc += float(wi) * c["state_dict"][k].double()
        out["state_dict"][k] = acc.to(out["state_dict"][k].dtype)
    out[CHECKPOINT_KEY] = {**out[CHECKPOINT_KEY], "posthoc_ema": {"gamma": float(gamma), "steps": steps, "weights": w.tolist()}}
    return out


def write_averaged_run(run_dir: str | Path, gamma: float, out_dir: str | Path) -> Path:
    """A run directory (checkpoints/last.ckpt, run.json) that samples with the γ-averaged EMA networks
    of `run_dir`'s snapshots; generate.py, evaluate.py and the benchmarks read it as any run."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    paths = snapshot_paths(run_dir)
    ckpt = average_snapshots(paths, gamma)
    target = last_checkpoint(out_dir)
    with atomic_path(target, suffix=".ckpt") as tmp:
        torch.save(ckpt, tmp)
    info = json.loads((run_dir / "run.json").read_text()) if (run_dir / "run.json").exists() else {}
    info["posthoc_ema"] = {"source": str(run_dir), **ckpt[CHECKPOINT_KEY]["posthoc_ema"],
                           "snapshots": [p.name for p in paths]}
    atomic_write_json(out_dir / "run.json", info)
    return out_dir
