"""LightningModule: EDM + MLP denoiser on α̂, loss L = (1 − λ) L_α + λ L_C, EMA of weights.

A thin adapter around `spodify.diffusion`, made of built objects as in lightning-hydra-template
(`instantiate_parts(cfg)`, by `_target_`): the network F (`model._target_`), the optimizer and the
learning-rate schedule as partials (`optim._target_`, `scheduler._target_`, `_partial_: true`) and,
with `guide.enabled`, autoguidance's weaker network (`guide.model._target_`). The loss is built here
from `loss.*`: it needs the data statistics known only at setup, and its key `lambda` cannot be a
Python argument name. The module holds the preconditioned networks `net` (trained) and `net_ema`
(the EMA, `spodify.training.ema`, used for validation, previews and sampling — NVlabs/edm's layout),
and `guide` / `guide_ema` beside them, so the checkpoint's state dict carries all four.

Resume is exact on one device: the checkpoint also holds the random generators' states
(`rng_states`, restored in on_train_start, after seed_everything) and the unlogged training sums
(`spodify.training.logsums`), and the EMA update and log flush of step t run in `optimizer_step`,
before any callback checkpoints step t. Per-step work stays on the device: the sums are sent to the
logger every `monitor.log_every_n_steps` steps (one host sync per interval, not per step).

Under DDP (trainer.strategy=ddp): every rank computes α_min, α_max and σ_data from the
same artifact (identical numbers, no communication); gradients are all-reduced, so
`net` and hence `net_ema` stay identical on every rank (checked at the end of training:
`replicas_in_sync`); each rank draws its own noise (seed + rank) on its own shard of the
data; the logged training sums are all-reduced once per logging interval, so
TensorBoard (rank 0) shows the loss over all ranks' samples.

The guide (Karras et al. 2024) trains on the same batches with independent noise, with its own
instance of the optimizer partial at a constant learning rate, clipped at optim.grad_clip, stepped
in `on_before_optimizer_step` so gradient accumulation holds for both; its state is saved in the
checkpoint beside Lightning's optimizer. Sampling then uses D_guide + w (D − D_guide).

The checkpoint's "spodify" entry holds what generation needs besides the weights:
α_min, α_max, σ_data, d, m, the artifact's path and content hash, the full config.
"""

from __future__ import annotations

import copy
import math
import random
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional

import lightning.pytorch as pl
import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torch import Tensor, nn

from spodify.config import OptimConfig, SchedulerConfig, as_dict
from spodify.diffusion.denoiser import count_parameters
from spodify.diffusion.edm import EDMPrecond
from spodify.diffusion.generator import (
    CHECKPOINT_KEY,
    Generator,
    check_artifact_hash,
    check_checkpoint_targets,
    guidance_of,
    load_checkpoint,
    trains_on_projected,
)
from spodify.diffusion.loss import SpoDifyLoss
from spodify.diffusion.normalize import AlphaNormalizer
from spodify.diffusion.targets import check_config_targets
from spodify.training import conditioning
from spodify.training.ema import WeightEMA
from spodify.training.logsums import TrainingSums, sigma_bin_edges, sigma_bin_names

VAL_SUMS = ("loss", "loss_alpha", "loss_basis", "count")  # the validation sums (float64, one vector: one reduce)


@dataclass
class _HotState:
    """Settings and caches touched every training step (no OmegaConf lookups in the hot path)."""

    log_every: int
    grad_clip: float
    t_log: Optional[float] = None
    loss: Optional[SpoDifyLoss] = None
    params: Optional[list[Tensor]] = None


RNG_KEY = "rng_states"  # the checkpoint entry of the random generators' states (`rng_states`)
LOG_SUMS_KEY = "train_log_sums"  # the checkpoint entry of the unlogged training sums (`TrainingSums.state`)


def rng_states() -> dict[str, Any]:
    """The global random generators' states as plain data a weights_only load reads: torch (CPU, and
    every CUDA device's), numpy's legacy global generator, Python's `random`."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, mt, gauss = random.getstate()
    out: dict[str, Any] = {"torch": torch.get_rng_state(), "numpy": [kind, torch.from_numpy(np.asarray(keys, dtype=np.int64)), int(pos),
                           int(has_gauss), float(cached)], "python": [int(version), list(mt), gauss]}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def set_rng_states(state: dict[str, Any]) -> None:
    """Restore what `rng_states` saved (a generator it does not hold is left as it is)."""
    if "torch" in state:
        torch.set_rng_state(state["torch"].cpu())
    if "numpy" in state:
        kind, keys, pos, has_gauss, cached = state["numpy"]
        np.random.set_state((kind, np.asarray(keys, dtype=np.uint32), int(pos), int(has_gauss), float(cached)))
    if "python" in state:
        version, mt, gauss = state["python"]
        random.setstate((int(version), tuple(int(v) for v in mt), gauss))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])




SCHEDULE_KEYS = ("warmup_steps", "decay_steps")  # in optim.* in configs saved before scheduler.* existed


class ModuleParts(NamedTuple):
    """What a SpoDifyModule is made of (`instantiate_parts`)."""

    net: nn.Module
    optimizer: Callable[..., torch.optim.Optimizer]
    scheduler: Optional[Callable[..., torch.optim.lr_scheduler.LRScheduler]]
    guide: Optional[nn.Module]


def instantiate_parts(cfg: DictConfig | dict) -> ModuleParts:
    """The objects a SpoDifyModule is made of, from a training config by `_target_` (Hydra):

      net        `model._target_` built with `d` (the raw network F; conf/model/)
      optimizer  `optim._target_` as a partial (`_partial_: true`): the module calls it with its
                 parameters (and `fused` where the device has the fused kernel); optim.grad_clip is the module's
      scheduler  `scheduler._target_` as a partial: the module calls it with the optimizer, max_steps
                 and step_of (`spodify.training.schedule.WarmupStableDecay`)
      guide      with guide.enabled, `guide.model._target_` built with `d` (autoguidance's weaker network), else None

    Missing keys take the schemas' defaults (a config saved before `optim` had a `_target_` gets AdamW;
    one with optim.warmup_steps / decay_steps, before scheduler.*, gets them as the schedule's).
    Every `_target_` in cfg must be on the allow-list (`spodify.diffusion.targets`), checked before Hydra imports any.
    """
    check_config_targets(cfg, "training config")
    d = int(cfg["d"])
    net = instantiate(cfg["model"], d=d)
    optim = {**as_dict(OptimConfig()), **as_dict(cfg["optim"])}
    moved = {k: optim.pop(k) for k in SCHEDULE_KEYS if k in optim}
    optim.pop("grad_clip")
    optimizer = instantiate(optim, _convert_="all")
    scheduler = instantiate({**as_dict(SchedulerConfig()), **moved, **as_dict(cfg.get("scheduler") or {})}, _convert_="all")
    guide_cfg = cfg.get("guide") or {}
    guide = instantiate(guide_cfg["model"], d=d) if guide_cfg.get("enabled") else None
    return ModuleParts(net, optimizer, scheduler, guide)


class SpoDifyModule(pl.LightningModule):
    """The LightningModule of a run, made of built objects (lightning-hydra-template's split):

    cfg: the training config (TrainConfig as a DictConfig or plain dict): EMA, loss, monitor
    settings, and the record every checkpoint keeps; net: the raw network F (wrapped here in
    EDMPrecond); optimizer: a partial that takes the parameters; scheduler: a partial that takes the
    optimizer (None: a constant learning rate); guide: autoguidance's raw network (None: no guide).
    `instantiate_parts` builds all four from cfg; `SpoDifyModule.from_config(cfg)` does all of it.
    """

    def __init__(self, cfg: DictConfig | dict, net: nn.Module, optimizer: Callable[..., torch.optim.Optimizer],
                 scheduler: Optional[Callable[..., torch.optim.lr_scheduler.LRScheduler]] = None,
                 guide: Optional[nn.Module] = None) -> None:
        super().__init__()
        container = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True) if isinstance(cfg, DictConfig) else copy.deepcopy(cfg)
        self.save_hyperparameters({"cfg": container})
        self.cfg = OmegaConf.create(container)
        c = self.cfg
        self.d = int(c.d)
        self.net = EDMPrecond(net, sigma_data=1.0)
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.net_ema = copy.deepcopy(self.net).requires_grad_(False) if c.ema.enabled else None
        self.guide = EDMPrecond(guide, sigma_data=1.0) if guide is not None else None
        self.guide_ema = copy.deepcopy(self.guide).requires_grad_(False) if c.ema.enabled and guide is not None else None
        self.guide_optimizer: Optional[torch.optim.Optimizer] = None
        self._guide_optimizer_state: Optional[dict] = None  # from a checkpoint, until the optimizer exists
        # Two averagers: the guide's stops with its training (guide.train_steps), the main network's does not.
        self.ema = WeightEMA.from_config([(self.net, self.net_ema)], c.ema) if c.ema.enabled else None
        self.guide_averager = WeightEMA.from_config([(self.guide, self.guide_ema)], c.ema) if self.guide_ema is not None else None
        steps = (c.get("guide") or {}).get("train_steps") if self.guide is not None else None
        self.guide_train_steps: Optional[int] = None if steps is None else int(steps)
        self.num_parameters = count_parameters(self.net)
        self.lam = float(c.loss["lambda"])
        self.basis_mode = str(c.loss.basis_mode)
        self.normalizer: Optional[AlphaNormalizer] = None
        self.info: dict[str, Any] = {}
        self.register_buffer("alpha_min_t", torch.zeros(self.d), persistent=False)
        self.register_buffer("scale_t", torch.ones(self.d), persistent=False)
        self.register_buffer("sigma_edges", sigma_bin_edges(c.loss.P_mean, c.loss.P_std, c.monitor.sigma_bins), persistent=False)
        self.register_buffer("V", None, persistent=False)  # V_d (m, d), basis_mode=materialize only
        # Per-step state lives in a plain object: no OmegaConf lookups or nn.Module.__setattr__ in the hot path.
        self.hot = _HotState(log_every=max(1, int(c.monitor.log_every_n_steps)), grad_clip=float(c.optim.grad_clip or 0.0))
        self.sums = TrainingSums(self.sigma_edges.numel() + 1, guide=self.guide is not None)
        self.start_step = 0
        self.t_train_start: Optional[float] = None
        self.interval_rates: list[float] = []
        self.replicas_in_sync: Optional[bool] = None  # set at the end of a multi-process fit
        self._rng_to_restore: Optional[dict] = None  # a checkpoint's RNG states, until on_train_start

    @classmethod
    def from_config(cls, cfg: DictConfig | dict) -> "SpoDifyModule":
        """The module of a training config, its parts built by `_target_` (`instantiate_parts`)."""
        return cls(cfg, *instantiate_parts(cfg))

    # --------------------------------------------------------------------- data statistics

    def set_data_stats(self, normalizer: AlphaNormalizer, sigma_data: float, info: dict) -> None:
        """α_min, α_max, σ_data of the training α̂ and the artifact facts (path, hash, m)."""
        self.normalizer = normalizer
        self.alpha_min_t.copy_(torch.as_tensor(normalizer.alpha_min, dtype=torch.float32))
        self.scale_t.copy_(torch.as_tensor(normalizer.scale, dtype=torch.float32))
        for net in (self.net, self.net_ema, self.guide, self.guide_ema):
            if net is not None:
                net.sigma_data.fill_(float(sigma_data))
        self.info = dict(info, sigma_data=float(sigma_data), d=self.d)

    @property
    def trains_on_projected(self) -> bool:
        """train_rows=all: the unselected shapes projected onto the basis are training rows too."""
        return trains_on_projected(self.cfg)

    @property
    def sigma_data(self) -> float:
        return float(self.info.get("sigma_data", self.net.sigma_data))

    @property
    def denoiser(self) -> EDMPrecond:
        """The network to sample from: the EMA if there is one."""
        return self.net_ema if self.net_ema is not None else self.net

    @property
    def guide_denoiser(self) -> Optional[EDMPrecond]:
        """Autoguidance's weaker network (its EMA if there is one); None without guide.enabled."""
        return self.guide_ema if self.guide_ema is not None else self.guide

    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if dm is None or self.normalizer is not None and self.info.get("artifact_hash") == dm.artifact.content_hash:
            return
        if dm.d != self.d:
            raise ValueError(f"datamodule d={dm.d} but model d={self.d}")
        art = dm.artifact
        self.set_data_stats(
            dm.normalizer,
            dm.sigma_data,
            {"artifact_dir": str(Path(art.root).resolve()), "artifact_hash": art.content_hash, "m": art.num_coefficients,
             "limiter": art.meta.get("limiter", art.meta.get("row_settings", {}).get("limiter")),
             **(dm.label_info() if hasattr(dm, "label_info") else {})},  # categories and their counts (issue 28)
        )
        if hasattr(dm, "categories"):
            conditioning.check_categories(self, dm.categories)
        if self.basis_mode == "materialize" and self.V is None:
            # Lightning moves registered buffers to the device with the module.
            self.V = dm.basis_tensor().to(self.device)

    def _loss_fn(self) -> SpoDifyLoss:
        """The loss on this module's device (rebuilt after a device move or new statistics)."""
        loss = self.hot.loss
        if loss is None or loss.s is not self.scale_t or loss.alpha_min is not self.alpha_min_t:
            c = self.cfg.loss
            loss = SpoDifyLoss(self.lam, self.alpha_min_t, self.scale_t, c.P_mean, c.P_std, self.basis_mode)
            self.hot.loss = loss
        return loss

    # --------------------------------------------------------------------- optimisation

    def configure_optimizers(self):
        o = self.cfg.optim
        factory = self.optimizer_factory
        device_kwargs = {}
        if "fused" in getattr(factory, "keywords", {}):  # optim.fused, where this device has the fused kernel
            device_kwargs["fused"] = (bool(o.fused) and self._fused_supported()) or None
        opt = factory(self.net.parameters(), **device_kwargs)
        self._make_guide_optimizer(factory, device_kwargs)
        if self.scheduler_factory is None:
            return opt
        max_steps = int(self.trainer.max_steps) if self._trainer is not None else 0
        # the trainer's global step, not the scheduler's own counter: a run resumed from a
        # checkpoint saved without this schedule still decays at the right steps
        step_of = (lambda _: int(self.trainer.global_step)) if self._trainer is not None else None
        sched = self.scheduler_factory(opt, max_steps=max_steps, step_of=step_of)
        if getattr(sched, "constant", False):
            return opt
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    def _make_guide_optimizer(self, factory: Callable[..., torch.optim.Optimizer], device_kwargs: dict) -> None:
        """The guide's own optimizer (the same partial, constant lr), stepped by this module, not by Lightning."""
        if self.guide is not None:
            self.guide_optimizer = factory(self.guide.parameters(), **device_kwargs)
            if self._guide_optimizer_state is not None:  # resumed: the state on_load_checkpoint kept
                self.guide_optimizer.load_state_dict(self._guide_optimizer_state)
                self._guide_optimizer_state = None

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        """Step the guide with the main network's step (after accumulation), then clear its gradients."""
        if self.guide_optimizer is None:
            return
        params = [p for p in self.guide.parameters() if p.grad is not None]
        if params:
            if self.hot.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, self.hot.grad_clip, foreach=True)
            self.guide_optimizer.step()
        self.guide_optimizer.zero_grad(set_to_none=True)

    def _fused_supported(self) -> bool:
        return self.device.type in ("cuda", "cpu", "mps", "xpu")

    def configure_gradient_clipping(self, optimizer, gradient_clip_val=None, gradient_clip_algorithm=None) -> None:
        """Clip the global gradient norm to optim.grad_clip.

        With fused AdamW the clipping costs no extra pass over the gradients: the
        optimiser divides them by `grad_scale` = max(1, ‖g‖/max_norm) inside its kernel
        (the hook AMP's GradScaler uses). Otherwise the gradients are scaled in place.
        The norm is accumulated for logging (train/grad_norm) without a host sync.
        """
        hot = self.hot
        max_norm = gradient_clip_val if gradient_clip_val else hot.grad_clip
        if hot.params is None:
            hot.params = list(self.net.parameters())
        grads = [p.grad for p in hot.params if p.grad is not None]
        if not grads:
            return
        norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        self.sums.add_at(self.sums.slots.grad_norm, norm)
        if not max_norm or max_norm <= 0:
            return
        scale = (norm / float(max_norm)).clamp(min=1.0).float()
        opt = getattr(optimizer, "_optimizer", optimizer)
        scaler = getattr(getattr(self._trainer, "precision_plugin", None), "scaler", None)
        if opt.defaults.get("fused") and scaler is None:  # AMP's GradScaler owns grad_scale under 16-mixed
            opt.grad_scale = scale
        else:
            torch._foreach_div_(grads, scale)

    def guide_trains_at(self, step: int) -> bool:
        """Whether the guide trains in optimiser step `step` (1-based): every step, or the first
        guide.train_steps; after those the guide and its EMA stay as they are."""
        return self.guide is not None and (self.guide_train_steps is None or step <= self.guide_train_steps)

    def training_step(self, batch: Tensor | list[Tensor], batch_idx: int) -> Tensor:
        y, labels = conditioning.batch_labels(batch)
        labels = conditioning.training_labels(self, labels)  # None unless class-conditional; label dropout
        terms = self._loss_fn()(self.net, y, V=self.V, class_labels=labels)
        self.sums.add(terms, self.sigma_edges)
        if not self.guide_trains_at(int(self.global_step) + 1):
            self.sums.guide = False  # a frozen guide has no training loss to log
            return terms.loss.mean()
        guide_terms = self._loss_fn()(self.guide, y, V=self.V, class_labels=labels)  # its own σ and noise draws
        self.sums.add_at(self.sums.slots.guide_loss, guide_terms.loss.detach().sum())
        return terms.loss.mean() + guide_terms.loss.mean()  # disjoint parameters: each network gets its own gradient

    def optimizer_step(self, epoch: int, batch_idx: int, optimizer: Any, optimizer_closure: Optional[Callable[[], Any]] = None) -> None:
        """Step the optimizer, then update the EMA and flush the logs of that step, here and not in
        on_train_batch_end: Lightning calls the callbacks' on_train_batch_end (ModelCheckpoint writes
        step_NNNNNN.ckpt and last.ckpt there) before the module's, so work done there would be missing
        from the checkpoint of its own step. The trainer counts this step once the hook returns, so it
        is step global_step + 1 here."""
        super().optimizer_step(epoch, batch_idx, optimizer, optimizer_closure)
        t = int(self.trainer.global_step) + 1 if self._trainer is not None else 0
        with torch.no_grad():
            self._update_ema(t)
        if self.sums.steps >= self.hot.log_every:
            self._flush_logs(step=t)

    def _update_ema(self, t: Optional[int] = None) -> None:
        """The EMA update after optimiser step t (default: the trainer's global step, 0 without a
        trainer); under a trainer once per optimiser step (gradient accumulation calls it per micro-batch)."""
        if self.ema is None:
            return
        if t is None:
            t = self.trainer.global_step if self._trainer is not None else 0
        self.ema.update(t, once_per_step=self._trainer is not None)
        if self.guide_averager is not None and self.guide_trains_at(t):
            self.guide_averager.update(t, once_per_step=self._trainer is not None)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        info = checkpoint.get(CHECKPOINT_KEY)
        if info is None:
            raise ValueError("not a SpoDify checkpoint: it has no 'spodify' entry (α statistics, artifact hash)")
        check_checkpoint_targets(checkpoint, f"checkpoint {getattr(self._trainer, 'ckpt_path', None) or ''}".strip())
        dm = getattr(self._trainer, "datamodule", None) if self._trainer is not None else None
        if dm is not None and dm.artifact is not None:
            check_artifact_hash(info, dm.artifact.root, dm.artifact.content_hash, getattr(self._trainer, "ckpt_path", None))
        normalizer = AlphaNormalizer(np.asarray(info["alpha_min"], dtype=np.float64), np.asarray(info["alpha_max"], dtype=np.float64))
        keep = {k: v for k, v in info.items() if k not in ("alpha_min", "alpha_max", "config")}
        self.set_data_stats(normalizer, info["sigma_data"], keep)
        for averager in (self.ema, self.guide_averager):
            if averager is not None:
                averager.reset()
        self.hot.params = None
        self._rng_to_restore = checkpoint.get(RNG_KEY)  # set in on_train_start, after anything that seeds
        self.sums.load_state(checkpoint.get(LOG_SUMS_KEY))
        state = checkpoint.get("guide_optimizer")
        if state is not None and self.guide_optimizer is not None:  # optimizers already built (restore after setup)
            self.guide_optimizer.load_state_dict(state)
        else:
            self._guide_optimizer_state = state  # loaded by configure_optimizers

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        if self.normalizer is None:
            raise RuntimeError("cannot checkpoint before the data statistics are set (call set_data_stats or fit)")
        checkpoint[CHECKPOINT_KEY] = dict(
            self.info,
            alpha_min=self.normalizer.alpha_min.tolist(),
            alpha_max=self.normalizer.alpha_max.tolist(),
            num_parameters=self.num_parameters,
            config=OmegaConf.to_container(self.cfg, resolve=True, enum_to_str=True),
            format_version=1,
        )
        if self.guide_optimizer is not None:
            checkpoint["guide_optimizer"] = self.guide_optimizer.state_dict()
        checkpoint[RNG_KEY] = rng_states()
        checkpoint[LOG_SUMS_KEY] = self.sums.state()  # the interval in progress: a resumed run logs the same means

    # --------------------------------------------------------------------- logging without per-step syncs

    def sigma_bin_names(self) -> list[str]:
        return sigma_bin_names(self.sigma_edges)

    def _flush_logs(self, progress_bar: bool = True, step: Optional[int] = None) -> None:
        """Send the interval's means to the logger at `step` (default: the trainer's global step) and reset the sums."""
        hot, sums = self.hot, self.sums
        if sums.acc is None or sums.steps == 0:
            return
        world = self._world_size()
        acc = sums.acc
        if world > 1:  # every rank flushes at the same steps (sums.steps counts optimiser steps): one all-reduce
            acc = self.trainer.strategy.reduce(acc.clone(), reduce_op="sum")
        metrics = sums.means(acc.tolist(), world, self.sigma_bin_names())
        now = time.perf_counter()
        if hot.t_log is not None:
            rate = sums.steps / (now - hot.t_log)
            self.interval_rates.append(rate)
            metrics["train/it_per_s"] = rate
        hot.t_log = now
        if self.logger is not None:
            self.logger.log_metrics(metrics, step=self.global_step if step is None else step)
        if progress_bar:
            self.log("loss", metrics["train/loss"], prog_bar=True, logger=False, on_step=True, on_epoch=False)
        sums.reset()

    def _world_size(self) -> int:
        return int(self.trainer.world_size) if self._trainer is not None else 1

    def on_train_start(self) -> None:
        resumed_rng, self._rng_to_restore = self._rng_to_restore, None
        if self._world_size() > 1:
            # Same init on every rank (seed_everything, and DDP broadcasts rank 0's weights), but
            # independent σ and η per rank: otherwise rank r's k-th sample gets the same noise on every rank.
            # A checkpoint holds rank 0's generators only: a resumed rank starts a stream of its own at the
            # resumed step (no replay of step 0's noise, but not the uninterrupted run's draws).
            torch.manual_seed(int(self.cfg.seed) + 1_000_003 * int(self.global_rank) + 7_919 * int(self.global_step))
        elif resumed_rng is not None:  # resumed: continue the generators where the checkpoint left them
            set_rng_states(resumed_rng)
        self.start_step = int(self.global_step)  # > 0 when resumed
        self.t_train_start = time.perf_counter()  # after prepare_data (artifact build) and setup
        self.hot.t_log = None
        if self.logger is not None:
            self.logger.log_metrics({"model/num_parameters": float(self.num_parameters)}, step=self.global_step)

    def on_train_end(self) -> None:
        self._flush_logs(progress_bar=False)
        if self._world_size() > 1:
            self.replicas_in_sync = self.check_replicas_in_sync()

    @torch.no_grad()
    def check_replicas_in_sync(self) -> bool:
        """Collective: True if `net`, `net_ema` (and the guide's pair) are bitwise the same on every rank.

        Compares per-tensor float64 sums and position-weighted sums (a cheap fingerprint)
        gathered from all ranks; warns naming the first tensor that differs.
        """
        named = [(f"net.{k}", p) for k, p in self.net.named_parameters()]
        for prefix, extra in (("net_ema", self.net_ema), ("guide", self.guide), ("guide_ema", self.guide_ema)):
            if extra is not None:
                named += [(f"{prefix}.{k}", p) for k, p in extra.named_parameters()]
        fp = torch.stack([torch.stack([p.double().sum(), (p.double().flatten() * torch.arange(1, p.numel() + 1,
                          device=p.device, dtype=torch.float64).remainder(97)).sum()]) for _, p in named])
        gathered = self.all_gather(fp)  # (world, tensors, 2)
        diff = (gathered - gathered[0:1]).abs().amax(dim=(0, 2))
        if bool((diff > 0).any()):
            first = named[int(torch.nonzero(diff > 0)[0])][0]
            warnings.warn(f"DDP replicas differ after training (first: {first}): the EMA is not the same on every rank")
            return False
        return True

    # --------------------------------------------------------------------- validation on held-out α

    def on_validation_epoch_start(self) -> None:
        self._val_gen = torch.Generator(device=self.device).manual_seed(int(self.cfg.seed) + 12345)
        self._val_sums = torch.zeros(len(VAL_SUMS), device=self.device, dtype=torch.float64)

    @torch.no_grad()
    def validation_step(self, batch: Tensor | list[Tensor], batch_idx: int) -> None:
        y, labels = conditioning.batch_labels(batch)
        labels = conditioning.evaluation_labels(self, labels)
        repeats = max(1, math.ceil(256 / max(1, y.shape[0])))
        terms = self._loss_fn()(self.denoiser, y.repeat(repeats, 1), V=self.V, generator=self._val_gen,
                                class_labels=None if labels is None else labels.repeat(repeats))
        sums = {"loss": terms.loss.sum(), "loss_alpha": terms.loss_alpha.sum(), "loss_basis": terms.loss_basis.sum(),
                "count": torch.tensor(float(terms.loss.numel()), device=self.device)}
        self._val_sums += torch.stack([sums[name] for name in VAL_SUMS]).double()

    def on_validation_epoch_end(self) -> None:
        sums = self._val_sums
        if self._world_size() > 1:  # exact over all ranks' rows (whether every rank saw all rows or a shard)
            sums = self.trainer.strategy.reduce(sums.clone(), reduce_op="sum")
        s = dict(zip(VAL_SUMS, sums.tolist()))
        if s["count"] == 0:
            return
        self.log_dict(
            {f"val/{name}": s[name] / s["count"] for name in VAL_SUMS if name != "count"},
            prog_bar=False,
            on_step=False,
            on_epoch=True,
            sync_dist=True,  # the same number on every rank already (reduced above): the mean keeps it
        )

    # --------------------------------------------------------------------- sampling

    def generator(self) -> Generator:
        """The trained sampler (EMA network, normaliser, the run's sampler settings), no Lightning in it."""
        assert self.normalizer is not None, "no data statistics: load a checkpoint or fit first"
        weight, interval = guidance_of(self.cfg)
        weight = weight if self.guide is not None else 1.0
        return Generator(self.denoiser, self.normalizer, self.cfg.sampler, self.info, guide=self.guide_denoiser, guidance=weight,
                         guidance_interval=interval)

    def sample_alpha(self, latents: Tensor, progress: bool = False, **sampler_kwargs: Any) -> np.ndarray:
        """Latents (B, d) standard normal → denormalised α (B, d) float64 numpy, with the EMA network."""
        return self.generator().sample_alpha(latents, progress=progress, **sampler_kwargs)


def load_module(ckpt_path: str | Path, device: str | torch.device = "cpu") -> SpoDifyModule:
    """The whole LightningModule of a checkpoint (both networks, the loss, α statistics), in eval mode.

    For sampling, `spodify.diffusion.generator.Generator.from_checkpoint` needs no Lightning.
    """
    ckpt = load_checkpoint(ckpt_path)
    module = SpoDifyModule.from_config(ckpt["hyper_parameters"]["cfg"])
    module.on_load_checkpoint(ckpt)
    module.load_state_dict(ckpt["state_dict"])
    return module.to(device).eval()


__all__ = ["ModuleParts", "SpoDifyModule", "instantiate_parts", "load_module", "rng_states", "set_rng_states", "LOG_SUMS_KEY", "RNG_KEY",
           "VAL_SUMS"]
