"""LightningModule: EDM + MLP denoiser on α̂, loss L = (1 − λ) L_α + λ L_C, EMA of weights.

A thin adapter around `spodify.diffusion`, made of built objects as in
lightning-hydra-template: the network F (`model._target_`) and the optimizer as a partial
(`optim._target_`, `_partial_: true`), both from `instantiate_parts(cfg)`. The loss stays
built here from `loss.*`: it needs the data statistics known only at setup, and its key
`lambda` cannot be a Python argument name. It holds two copies of the preconditioned
network, `net` (trained) and `net_ema` (the EMA, used for validation, previews and
sampling — NVlabs/edm's layout), so the checkpoint's state dict carries both. Resume is
exact on one device: the checkpoint also holds the random generators' states (`rng_states`,
restored in on_train_start, after seed_everything) and the unlogged training sums, and the EMA
update and log flush of step t run in `optimizer_step`, before any callback checkpoints step t. The EMA's profile is `ema_beta`'s: EDM2's power function
(`ema.gamma`, the default: the iterates weighted ∝ τ^γ, a function of the step alone, so a
resumed run continues it exactly) or the exponential one (`ema.decay`). Per-step work stays on the device: loss terms and
σ-binned sums are accumulated in one tensor and sent to the logger every
`monitor.log_every_n_steps` steps (one host sync per interval, not per step).

Under DDP (trainer.strategy=ddp): every rank computes α_min, α_max and σ_data from the
same artifact (identical numbers, no communication); gradients are all-reduced, so
`net` and hence `net_ema` stay identical on every rank (checked at the end of training:
`replicas_in_sync`); each rank draws its own noise (seed + rank) on its own shard of the
data; the logged training sums are all-reduced once per logging interval, so
TensorBoard (rank 0) shows the loss over all ranks' samples.

With `guide.enabled` (autoguidance, Karras et al. 2024) the module trains a second, weaker
network `guide` (and its EMA `guide_ema`) on the same batches with independent noise: its
own AdamW at optim.lr (constant, no warm-up or decay, clipped at optim.grad_clip), stepped in
`on_before_optimizer_step` so gradient accumulation holds for both; its state is saved in the
checkpoint beside Lightning's optimizer. Sampling then uses D_guide + w (D − D_guide).

The checkpoint's "spodify" entry holds what generation needs besides the weights:
α_min, α_max, σ_data, d, m, the artifact's path and content hash, the full config.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any, Callable, Optional

import lightning.pytorch as pl
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor, nn

from spodify.diffusion.denoiser import count_parameters
from spodify.diffusion.edm import EDMPrecond
from spodify.config import OptimConfig, as_dict
from spodify.diffusion.generator import (CHECKPOINT_KEY, Generator, build_network, check_artifact_hash, check_checkpoint_targets,
                                         load_checkpoint)
from spodify.diffusion.targets import check_config_targets
from spodify.diffusion.loss import SpoDifyLoss
from spodify.diffusion.normalize import AlphaNormalizer


def lr_factor(step: int, max_steps: int, warmup_steps: int = 0, decay_steps: int = 0) -> float:
    """Learning-rate multiplier at optimiser step ``step`` (0-based): linear warm-up over the
    first ``warmup_steps``, constant, then linear decay to 0 over the last ``decay_steps`` of
    ``max_steps`` (warmup-stable-decay; ``decay_steps = 0``: constant to the end)."""
    f = min(1.0, (step + 1) / warmup_steps) if warmup_steps > 0 else 1.0
    if decay_steps > 0 and max_steps > 0:
        f *= min(1.0, max(0.0, (max_steps - step) / decay_steps))
    return f


def sigma_bin_edges(P_mean: float, P_std: float, bins: int) -> Tensor:
    """Inner edges of `bins` equal-probability bins of ln σ ~ N(P_mean, P_std²): (bins − 1,)."""
    nd = NormalDist(P_mean, P_std)
    return torch.tensor([nd.inv_cdf(k / bins) for k in range(1, bins)], dtype=torch.float32)


@dataclass(frozen=True)
class SumSlots:
    """Where each running sum sits in the on-device training vector (`_HotState.acc`, float32).

    One vector so that a logging interval costs one host sync (and one all-reduce under DDP).
    """

    bins: int  # σ bins (monitor.sigma_bins)
    LOSS = 0  # Σ L over samples
    LOSS_ALPHA = 1  # Σ L_α over samples
    LOSS_BASIS = 2  # Σ L_C over samples

    @property
    def loss_by_sigma(self) -> slice:  # Σ L of the samples in each σ bin
        return slice(3, 3 + self.bins)

    @property
    def count_by_sigma(self) -> slice:  # number of samples in each σ bin
        return slice(3 + self.bins, 3 + 2 * self.bins)

    @property
    def grad_norm(self) -> int:  # Σ ‖g‖ over optimiser steps
        return 3 + 2 * self.bins

    @property
    def guide_loss(self) -> int:  # Σ L of the autoguidance guide over samples (0 without one)
        return 4 + 2 * self.bins

    @property
    def size(self) -> int:
        return 5 + 2 * self.bins


VAL_SUMS = ("loss", "loss_alpha", "loss_basis", "count")  # the validation sums (float64, one vector: one reduce)


@dataclass
class _HotState:
    """Settings and counters touched every training step."""

    ema_decay: float
    ema_every: int
    ema_warmup: bool
    ema_gamma: Optional[float]
    log_every: int
    grad_clip: float
    slots: SumSlots
    acc: Optional[Tensor] = None  # on-device sums, laid out as `slots`
    acc_steps: int = 0
    acc_count: int = 0
    t_log: Optional[float] = None
    loss: Optional[SpoDifyLoss] = None
    params: Optional[list[Tensor]] = None
    ema_params: Optional[list[Tensor]] = None  # the EMA copies (net_ema, then guide_ema) …
    ema_sources: Optional[list[Tensor]] = None  # … and the trained tensors they follow (net, then guide)
    ema_last_step: Optional[int] = None  # the optimiser step of the last update (accumulation calls once per micro-batch)


def ema_beta(t: int, k: int = 1, *, decay: float = 0.999, warmup: bool = True, gamma: Optional[float] = None) -> float:
    """β of the EMA update θ_ema ← β θ_ema + (1 − β) θ_t after optimiser step t (1-based), k steps
    after the previous update.

    gamma set: the power-function profile (EDM2, Karras et al. 2024): β = ((t − k)/t)^(γ+1) (0 at
    t ≤ k: the first update copies θ), which telescopes to θ_ema(T) = Σ_τ (τ^(γ+1) − (τ−k)^(γ+1))
    / T^(γ+1) · θ_τ over the update steps τ = k, 2k, …, T — the iterates averaged with weights ∝ τ^γ.
    gamma None: the exponential profile β = decay^k, with warm-up min(β, (1 + t)/(10 + t)).
    """
    if gamma is not None:
        return 0.0 if t <= k else ((t - k) / t) ** (gamma + 1.0)
    beta = decay**k
    return min(beta, (1 + t) / (10 + t)) if warmup else beta


RNG_KEY = "rng_states"  # the checkpoint entry of the random generators' states (`rng_states`)
LOG_SUMS_KEY = "train_log_sums"  # the checkpoint entry of the unlogged training sums (`_HotState.acc`)


def rng_states() -> dict[str, Any]:
    """The global random generators' states as plain data a weights_only load reads: torch (CPU, and
    every CUDA device's), numpy's legacy global generator, Python's `random`."""
    import random

    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, mt, gauss = random.getstate()
    out: dict[str, Any] = {"torch": torch.get_rng_state(), "numpy": [kind, torch.from_numpy(np.asarray(keys, dtype=np.int64)), int(pos),
                           int(has_gauss), float(cached)], "python": [int(version), list(mt), gauss]}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def set_rng_states(state: dict[str, Any]) -> None:
    """Restore what `rng_states` saved (a generator it does not hold is left as it is)."""
    import random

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


OPTIMIZER_EXTRAS = ("warmup_steps", "decay_steps", "grad_clip")  # optim keys the module applies itself (not the optimizer's arguments)


def instantiate_parts(cfg: DictConfig | dict) -> tuple[nn.Module, Callable[..., torch.optim.Optimizer]]:
    """The objects a SpoDifyModule is made of, from a training config by `_target_` (Hydra):

      net        `model._target_` built with `d` (the raw network F; conf/model/)
      optimizer  `optim._target_` as a partial (`_partial_: true`): the module calls it with its
                 parameters (and `fused` where the device has the fused kernel)

    A config saved before `optim` had a `_target_` gets OptimConfig's (AdamW). Every `_target_` in
    cfg must be on the allow-list (`spodify.diffusion.targets`), checked before Hydra imports any.
    """
    from hydra.utils import instantiate

    check_config_targets(cfg, "training config")
    net = instantiate(cfg["model"], d=int(cfg["d"]))
    optim = {**as_dict(OptimConfig()), **as_dict(cfg["optim"])}
    optimizer = instantiate({k: v for k, v in optim.items() if k not in OPTIMIZER_EXTRAS}, _convert_="all")
    return net, optimizer


class SpoDifyModule(pl.LightningModule):
    """The LightningModule of a run, made of built objects (lightning-hydra-template's split):

    cfg: the training config (TrainConfig as a DictConfig or plain dict): EMA, loss, monitor
    settings, and the record every checkpoint keeps; net: the raw network F (wrapped here in
    EDMPrecond); optimizer: a partial that takes the parameters (`instantiate_parts` builds
    both from cfg; `SpoDifyModule.from_config(cfg)` does all of it).
    """

    def __init__(self, cfg: DictConfig | dict, net: nn.Module, optimizer: Callable[..., torch.optim.Optimizer]) -> None:
        super().__init__()
        container = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True) if isinstance(cfg, DictConfig) else copy.deepcopy(cfg)
        self.save_hyperparameters({"cfg": container})
        self.cfg = OmegaConf.create(container)
        c = self.cfg
        self.d = int(c.d)
        self.net = EDMPrecond(net, sigma_data=1.0)
        self.optimizer_factory = optimizer
        self.net_ema = copy.deepcopy(self.net).requires_grad_(False) if c.ema.enabled else None
        guide_cfg = c.get("guide") or {}
        self.guide: Optional[EDMPrecond] = None
        self.guide_ema: Optional[EDMPrecond] = None
        self.guide_optimizer: Optional[torch.optim.Optimizer] = None
        self._guide_optimizer_state: Optional[dict] = None  # from a checkpoint, until the optimizer exists
        if guide_cfg.get("enabled"):
            self.guide = EDMPrecond(build_network(guide_cfg["model"], self.d, "guide.model", "training config"), sigma_data=1.0)
            self.guide_ema = copy.deepcopy(self.guide).requires_grad_(False) if c.ema.enabled else None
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
        self.hot = _HotState(
            ema_decay=float(c.ema.decay), ema_every=max(1, int(c.ema.update_every)), ema_warmup=bool(c.ema.warmup),
            ema_gamma=None if c.ema.get("gamma") is None else float(c.ema.gamma),
            log_every=max(1, int(c.monitor.log_every_n_steps)), grad_clip=float(c.optim.grad_clip or 0.0),
            slots=SumSlots(self.sigma_edges.numel() + 1),
        )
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
        return str(self.cfg.get("train_rows", "fit")) == "all"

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
             "limiter": art.meta.get("limiter", art.meta.get("row_settings", {}).get("limiter"))},
        )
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
        warm, decay = int(o.warmup_steps or 0), int(getattr(o, "decay_steps", 0) or 0)
        if warm > 0 or decay > 0:
            max_steps = int(self.trainer.max_steps) if self._trainer is not None else 0
            if decay > 0 and max_steps <= 0:
                raise ValueError("optim.decay_steps needs trainer.max_steps > 0 (the decay ends at max_steps)")
            # the trainer's global step, not the scheduler's own counter: a run resumed from a
            # checkpoint saved without this schedule still decays at the right steps
            step_of = (lambda _: int(self.trainer.global_step)) if self._trainer is not None else (lambda n: n)
            sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda n: lr_factor(step_of(n), max_steps, warm, decay))
            return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
        return opt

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
        if hot.acc is not None:
            hot.acc[hot.slots.grad_norm] += norm
        if not max_norm or max_norm <= 0:
            return
        scale = (norm / float(max_norm)).clamp(min=1.0).float()
        opt = getattr(optimizer, "_optimizer", optimizer)
        scaler = getattr(getattr(self._trainer, "precision_plugin", None), "scaler", None)
        if opt.defaults.get("fused") and scaler is None:  # AMP's GradScaler owns grad_scale under 16-mixed
            opt.grad_scale = scale
        else:
            torch._foreach_div_(grads, scale)

    def training_step(self, batch: Tensor | list[Tensor], batch_idx: int) -> Tensor:
        y = batch[0] if isinstance(batch, (list, tuple)) else batch
        terms = self._loss_fn()(self.net, y, V=self.V)
        self._accumulate(terms)
        if self.guide is None:
            return terms.loss.mean()
        guide_terms = self._loss_fn()(self.guide, y, V=self.V)  # its own σ and noise draws
        self.hot.acc[self.hot.slots.guide_loss] += guide_terms.loss.detach().sum()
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
        if self.hot.acc_steps >= self.hot.log_every:
            self._flush_logs(step=t)

    @torch.no_grad()
    def _update_ema(self, t: Optional[int] = None) -> None:
        """θ_ema ← β θ_ema + (1 − β) θ every k steps after optimiser step t (default: the trainer's
        global step, 0 without a trainer), β from `ema_beta` (power or exponential profile)."""
        hot = self.hot
        if self.net_ema is None:
            return
        if t is None:
            t = self.trainer.global_step if self._trainer is not None else 0
        k = hot.ema_every
        if t % k:
            return
        if self._trainer is not None:
            if t == hot.ema_last_step:  # the same optimiser step again (gradient accumulation): θ has not moved
                return
            hot.ema_last_step = t
        beta = ema_beta(t, k, decay=hot.ema_decay, warmup=hot.ema_warmup, gamma=hot.ema_gamma)
        if hot.ema_params is None:
            hot.ema_params, hot.ema_sources = list(self.net_ema.parameters()), list(self.net.parameters())
            if self.guide_ema is not None:
                hot.ema_params += list(self.guide_ema.parameters())
                hot.ema_sources += list(self.guide.parameters())
        torch._foreach_lerp_(hot.ema_params, hot.ema_sources, 1.0 - beta)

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
        self.hot.ema_params = self.hot.ema_sources = self.hot.params = None
        self._rng_to_restore = checkpoint.get(RNG_KEY)  # set in on_train_start, after anything that seeds
        sums = checkpoint.get(LOG_SUMS_KEY)
        if sums is not None and sums.get("acc") is not None:
            self.hot.acc, self.hot.acc_steps, self.hot.acc_count = sums["acc"].clone(), int(sums["steps"]), int(sums["count"])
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
        hot = self.hot  # the logging interval in progress: a resumed run logs the same means at the same steps
        checkpoint[LOG_SUMS_KEY] = {"acc": None if hot.acc is None else hot.acc.detach().cpu().clone(), "steps": hot.acc_steps,
                                    "count": hot.acc_count}

    # --------------------------------------------------------------------- logging without per-step syncs

    def _accumulate(self, terms) -> None:
        """Add this step's loss sums, per σ bin too, to the on-device vector (`SumSlots`; no host sync)."""
        hot, slots = self.hot, self.hot.slots
        L = terms.loss.detach()
        if hot.acc is None:
            hot.acc = torch.zeros(slots.size, device=L.device, dtype=torch.float32)
        elif hot.acc.device != L.device:  # restored from a checkpoint (CPU) or moved: keep the sums
            hot.acc = hot.acc.to(L.device)
        acc = hot.acc
        idx = torch.bucketize(terms.sigma.detach().log(), self.sigma_edges)
        acc[slots.LOSS : slots.LOSS_BASIS + 1] += torch.stack([L.sum(), terms.loss_alpha.detach().sum(), terms.loss_basis.detach().sum()])
        hot.acc_count += L.numel()
        acc[slots.loss_by_sigma].index_add_(0, idx, L)
        acc[slots.count_by_sigma].index_add_(0, idx, torch.ones_like(L))
        hot.acc_steps += 1

    def sigma_bin_names(self) -> list[str]:
        edges = [-math.inf] + self.sigma_edges.tolist() + [math.inf]
        return [f"{math.exp(a):.3g}-{math.exp(b):.3g}" for a, b in zip(edges[:-1], edges[1:])]

    def _interval_metrics(self, sums: list[float], world: int) -> dict[str, float]:
        """The means logged for one interval, from its sums laid out as `SumSlots` (added over `world` ranks)."""
        hot, slots = self.hot, self.hot.slots
        n = max(hot.acc_count * world, 1)  # equal batches on every rank (DeviceBatches / DistributedSampler)
        metrics = {"train/loss": sums[slots.LOSS] / n, "train/loss_alpha": sums[slots.LOSS_ALPHA] / n,
                   "train/loss_basis": sums[slots.LOSS_BASIS] / n}
        for name, s, k in zip(self.sigma_bin_names(), sums[slots.loss_by_sigma], sums[slots.count_by_sigma]):
            if k > 0:
                metrics[f"train_loss_by_sigma/{name}"] = s / k
        if self.guide is not None:
            metrics["train/guide_loss"] = sums[slots.guide_loss] / n
        grad_norm = sums[slots.grad_norm] / world  # the same on every rank (gradients are all-reduced)
        if grad_norm > 0:
            metrics["train/grad_norm"] = grad_norm / hot.acc_steps
        return metrics

    def _flush_logs(self, progress_bar: bool = True, step: Optional[int] = None) -> None:
        """Send the interval's means to the logger at `step` (default: the trainer's global step) and reset the sums."""
        hot = self.hot
        if hot.acc is None or hot.acc_steps == 0:
            return
        world = self._world_size()
        acc = hot.acc
        if world > 1:  # every rank flushes at the same steps (acc_steps counts optimiser steps): one all-reduce
            acc = self.trainer.strategy.reduce(acc.clone(), reduce_op="sum")
        metrics = self._interval_metrics(acc.tolist(), world)
        now = time.perf_counter()
        if hot.t_log is not None:
            rate = hot.acc_steps / (now - hot.t_log)
            self.interval_rates.append(rate)
            metrics["train/it_per_s"] = rate
        hot.t_log = now
        if self.logger is not None:
            self.logger.log_metrics(metrics, step=self.global_step if step is None else step)
        if progress_bar:
            self.log("loss", metrics["train/loss"], prog_bar=True, logger=False, on_step=True, on_epoch=False)
        hot.acc.zero_()
        hot.acc_steps = hot.acc_count = 0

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
            import warnings

            warnings.warn(f"DDP replicas differ after training (first: {first}): the EMA is not the same on every rank")
            return False
        return True

    # --------------------------------------------------------------------- validation on held-out α

    def on_validation_epoch_start(self) -> None:
        self._val_gen = torch.Generator(device=self.device).manual_seed(int(self.cfg.seed) + 12345)
        self._val_sums = torch.zeros(len(VAL_SUMS), device=self.device, dtype=torch.float64)

    @torch.no_grad()
    def validation_step(self, batch: Tensor | list[Tensor], batch_idx: int) -> None:
        y = batch[0] if isinstance(batch, (list, tuple)) else batch
        repeats = max(1, math.ceil(256 / max(1, y.shape[0])))
        terms = self._loss_fn()(self.denoiser, y.repeat(repeats, 1), V=self.V, generator=self._val_gen)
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
        g = self.cfg.get("guide") or {}
        weight = float(g.get("weight", 1.0)) if self.guide is not None else 1.0
        interval = (float(g.get("sigma_lo", 0.0)), float(g.get("sigma_hi", float("inf"))))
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


__all__ = ["SpoDifyModule", "check_artifact_hash", "ema_beta", "instantiate_parts", "load_module", "lr_factor", "rng_states", "set_rng_states",
           "sigma_bin_edges", "CHECKPOINT_KEY", "OPTIMIZER_EXTRAS", "RNG_KEY"]
