"""train.py's body: config → DataModule + LightningModule + Trainer → fit → last.ckpt + run.json.

The run directory is Hydra's output directory (outputs/train/<timestamp>, or
multirun/train/<timestamp>/<overrides> in a sweep). It receives
  checkpoints/last.ckpt     EMA + raw weights, optimiser, α statistics, artifact hash
  tensorboard/              losses, σ-binned loss, lr, validation, previews
  previews/step_*.png       the preview grids
  run.json                  d, λ, limiter, parameters, steps, wall time, it/s, memory, paths

Several devices or nodes (Lightning DDP): `trainer=ddp trainer.devices=N trainer.num_nodes=M`
(conf/trainer/ddp.yaml; docs/scaling.md). Every rank runs this function; only global
rank 0 writes run.json (with world_size and replicas_in_sync).

Resume: `ckpt_path=last` with `hydra.run.dir=<old run dir>` continues in place;
`ckpt_path=<file>` resumes from any checkpoint into a new run directory.
On one device a resumed run continues bit for bit (tests/test_resume.py): the seed still
initialises the networks, and the checkpoint's RNG states then replace the seeded ones.
"""

from __future__ import annotations

import logging
import os
import resource
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import lightning.pytorch as pl
import torch
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint, TQDMProgressBar
from lightning.pytorch.loggers import TensorBoardLogger
from omegaconf import DictConfig, OmegaConf

from spodify.config import as_dict
from spodify.diffusion.denoiser import count_parameters
from spodify.diffusion.generator import last_checkpoint
from spodify.io import atomic_write_json
from spodify.training.callbacks import PreviewCallback
from spodify.training.conditioning import with_class_labels
from spodify.training.datamodule import SpectralDataModule
from spodify.training.module import SpoDifyModule, instantiate_parts
from spodify.validation import validate_config


def _hydra_logging() -> None:
    """Under Hydra, let Lightning's messages reach Hydra's handlers only (console + <run>/train.log), once."""
    lightning_logger = logging.getLogger("lightning.pytorch")
    for h in list(lightning_logger.handlers):
        lightning_logger.removeHandler(h)


def run_dir_of(cfg: DictConfig) -> Path:
    """Hydra's output directory when running under Hydra, else cfg.run_dir or outputs/train/manual."""
    if HydraConfig.initialized():
        _hydra_logging()
        return Path(HydraConfig.get().runtime.output_dir)
    return Path(cfg.get("run_dir") or "outputs/train/manual")


def resolve_ckpt_path(ckpt_path: Optional[str], run_dir: Path) -> Optional[str]:
    """None → fresh run; "last" → <run_dir>/checkpoints/last.ckpt if it exists; else the given file."""
    if ckpt_path in (None, "", "null"):
        return None
    if ckpt_path == "last":
        last = last_checkpoint(run_dir)
        if last.exists():
            return str(last)
        print(f"[train] ckpt_path=last but {last} does not exist: starting a fresh run "
              f"(to resume a run in place pass hydra.run.dir=<that run's directory>)")
        return None
    if not Path(ckpt_path).exists():
        raise FileNotFoundError(f"ckpt_path={ckpt_path} does not exist")
    return str(ckpt_path)


def peak_rss_mb() -> float:
    """This process' peak resident memory (VmHWM). ru_maxrss is not used: Linux carries it over exec from the parent."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def peak_memory_mb(device: torch.device) -> dict[str, float]:
    out = {"cpu_max_rss_mb": peak_rss_mb()}
    if device.type == "cuda":
        out["cuda_max_allocated_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
    return out


def build(cfg: DictConfig, run_dir: Path, logger: bool = True):
    """The DataModule, LightningModule (its parts built by `_target_`) and Trainer of a training config."""
    cfg = with_class_labels(cfg)  # model.num_classes from the data's categories when conditional (issue 28)
    dm = datamodule_of(cfg)
    module = SpoDifyModule(cfg, *instantiate_parts(cfg))  # model, optim, scheduler, guide.model by _target_
    if cfg.get("compile"):
        module.net.model.compile()  # in place: state-dict keys (and checkpoints) stay the same
    kwargs = {"log_every_n_steps": cfg.monitor.log_every_n_steps, **as_dict(cfg.trainer)}  # conf/trainer/, TrainerConfig
    tb = TensorBoardLogger(save_dir=str(run_dir), name="tensorboard", version="", default_hp_metric=False) if logger else False
    # Gradient clipping is the module's (optim.grad_clip, folded into fused AdamW); trainer.gradient_clip_val overrides it.
    trainer = pl.Trainer(default_root_dir=str(run_dir), logger=tb, callbacks=callbacks_of(cfg, run_dir, kwargs, bool(tb)), **kwargs)
    return dm, module, trainer


def datamodule_of(cfg: DictConfig) -> SpectralDataModule:
    """α̂ of the run's artifact (artifact_dir, or built from data + encoder under paths.cache_dir)."""
    return SpectralDataModule(
        d=cfg.d,
        batch_size=cfg.batch_size,
        artifact_dir=cfg.get("artifact_dir"),
        data_cfg=cfg.data,
        encoder_cfg=cfg.encoder,
        cache_dir=cfg.paths.cache_dir,
        on_device=cfg.data_on_device,
        num_workers=cfg.num_workers,
        seed=cfg.seed,
        train_rows=cfg.train_rows,
        alpha_normalization=cfg.alpha_normalization,
    )


def callbacks_of(cfg: DictConfig, run_dir: Path, trainer_kwargs: dict[str, Any], logger: bool) -> list[pl.Callback]:
    """last.ckpt every checkpoint_every_n_steps, the progress bar, the previews, and (with a logger) the lr."""
    m = cfg.monitor
    callbacks: list[pl.Callback] = []
    if trainer_kwargs.get("enable_checkpointing", True):
        keep = bool(cfg.get("keep_checkpoints"))  # step_NNNNNN.ckpt beside last.ckpt (scripts/average_snapshots.py)
        callbacks.append(ModelCheckpoint(dirpath=last_checkpoint(run_dir).parent, save_top_k=-1 if keep else 0, save_last=True,
                                         filename="step_{step:06d}", auto_insert_metric_name=False,
                                         every_n_train_steps=cfg.checkpoint_every_n_steps))
    if trainer_kwargs.get("enable_progress_bar", True):
        callbacks.append(TQDMProgressBar(refresh_rate=m.progress_refresh_rate))
    if m.preview_every_n_steps and m.preview_every_n_steps > 0:
        callbacks.append(PreviewCallback(m.preview_every_n_steps, m.num_preview_samples, m.preview_sampler_steps,
                                         m.preview_meshes, m.preview_points, m.preview_references,
                                         out_dir=run_dir / "previews", seed=cfg.seed))
    if logger:
        callbacks.append(LearningRateMonitor(logging_interval="step"))
    return callbacks


def train(cfg: DictConfig, run_dir: Optional[Path] = None) -> dict[str, Any]:
    """Fit one configuration; returns (and writes) run.json's contents."""
    validate_config(cfg, "train")  # before the run directory, the artifact or the model exist
    run_dir = Path(run_dir) if run_dir is not None else run_dir_of(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    if cfg.get("num_threads"):
        torch.set_num_threads(int(cfg.num_threads))
    pl.seed_everything(cfg.seed, workers=True, verbose=False)
    ckpt = resolve_ckpt_path(cfg.get("ckpt_path"), run_dir)
    dm, module, trainer = build(cfg, run_dir)
    print(f"[train] run dir {run_dir}")
    print(f"[train] denoiser {cfg.model._target_.rsplit('.', 1)[-1]} width={cfg.model.width} depth={cfg.model.depth}: "
          f"{module.num_parameters:,} parameters; d={cfg.d}, λ={cfg.loss['lambda']}, basis_mode={cfg.loss.basis_mode}")
    if module.guide is not None:
        print(f"[train] autoguidance: guide width={cfg.guide.model.width} depth={cfg.guide.model.depth}: "
              f"{count_parameters(module.guide):,} parameters, trained beside it; samples at weight {cfg.guide.weight}")
    t0 = time.perf_counter()
    trainer.fit(module, datamodule=dm, ckpt_path=ckpt, weights_only=True if ckpt else None)  # plain data only
    t_end = time.perf_counter()
    last = last_checkpoint(run_dir)
    trainer.save_checkpoint(str(last), weights_only=False)  # full state: resumable
    timing = FitTiming(wall_s=t_end - t0, train_s=t_end - module.t_train_start if module.t_train_start is not None else t_end - t0)
    result = run_record(cfg, module, trainer, timing, resumed_from=ckpt, checkpoint=last, run_dir=run_dir)
    if not trainer.is_global_zero:  # DDP: rank 0 reports for all (its ranks hold the same weights)
        return result
    atomic_write_json(run_dir / "run.json", result, sort_keys=False)
    print(f"[train] {result['steps_this_run']} steps in {timing.wall_s:.1f} s ({result['it_per_s'] or 0:.1f} it/s); checkpoint {last}")
    return result


@dataclass(frozen=True)
class FitTiming:
    """wall_s: trainer.fit from the call (artifact build and set-up included); train_s: from the first step."""

    wall_s: float
    train_s: float


IT_PER_S_DEFINITION = (
    "median over logging intervals of optimiser steps per second (robust to the intervals holding a validation or "
    "preview); overall = steps / train_time_s (from the first step, so validation and previews included); "
    "wall_time_s also counts building the artifact and set-up"
)


def run_record(cfg: DictConfig, module: SpoDifyModule, trainer: pl.Trainer, timing: FitTiming, resumed_from: Optional[str],
               checkpoint: Path, run_dir: Path) -> dict[str, Any]:
    """run.json: the settings that name the run, its size, speed, memory, artifact and checkpoint."""
    steps = int(trainer.global_step) - module.start_step
    rates, info, train_s = module.interval_rates, module.info, timing.train_s
    overall = steps / train_s if train_s > 0 else None
    return {
        "d": int(cfg.d),
        "lambda": float(cfg.loss["lambda"]),
        "basis_mode": str(cfg.loss.basis_mode),
        "limiter": info.get("limiter", cfg.encoder.limiter),
        "num_parameters": int(module.num_parameters),
        "model": OmegaConf.to_container(cfg.model, resolve=True),
        "guide": ({"weight": float(cfg.guide.weight), "num_parameters": count_parameters(module.guide),
                   "model": OmegaConf.to_container(cfg.guide.model, resolve=True)} if module.guide is not None else None),
        "batch_size": int(cfg.batch_size),
        "global_step": int(trainer.global_step),
        "steps_this_run": steps,
        "resumed_from": resumed_from,
        "wall_time_s": timing.wall_s,
        "train_time_s": train_s,
        "it_per_s": statistics.median(rates) if rates else overall,
        "it_per_s_overall": overall,
        "it_per_s_definition": IT_PER_S_DEFINITION,
        "peak_memory": peak_memory_mb(module.device),
        "device": str(module.device),
        "torch_threads": torch.get_num_threads(),
        "artifact_dir": info.get("artifact_dir"),
        "artifact_hash": info.get("artifact_hash"),
        "sigma_data": info.get("sigma_data"),
        "checkpoint": str(checkpoint.resolve()),
        "run_dir": str(run_dir.resolve()),
        "interrupted": bool(trainer.interrupted),
        "world_size": int(trainer.world_size),
        "strategy": type(trainer.strategy).__name__,
        "global_batch_size": int(cfg.batch_size) * int(trainer.world_size),
        "replicas_in_sync": module.replicas_in_sync,
        "command": " ".join(sys.argv),
        "pid": os.getpid(),
    }


__all__ = ["train", "build", "callbacks_of", "datamodule_of", "run_record", "resolve_ckpt_path", "run_dir_of", "peak_rss_mb"]
