"""A trained sampler: the EMA network, the α normaliser and σ_data — torch only, no Lightning.

    gen = Generator.from_checkpoint("outputs/train/<run>/checkpoints/last.ckpt")
    alpha = gen.sample_alpha(torch.randn(16, gen.d))        # (16, d) denormalised α, float64 numpy

The LightningModule (`spodify.training.module.SpoDifyModule`) samples through the same
object (`SpoDifyModule.generator()`), so training previews and generate.py share one
code path. A checkpoint's "spodify" entry (CHECKPOINT_KEY) carries what sampling needs
besides the weights: α_min, α_max, σ_data, d, the artifact's path and content hash and
the run's full config (whose `model` node names the network by `_target_`).

A run trained with `guide.enabled` also carries a weaker network (`guide_ema.*`): the
generator then samples with autoguidance at the run's `guide.weight`
(`spodify.diffusion.sampling.autoguided`); `sample_alpha(..., guidance=w)` overrides it
(1: the main network alone).

A class-conditional run (model.num_classes = K > 0, issue 28) samples given labels
(`sample_alpha(latents, class_labels=...)`; none given: labels drawn from the training
proportions, `mixture_labels`). It guides in one of two ways (`guidance_mode`):
autoguidance, D = D_guide(x | y) + w (D(x | y) − D_guide(x | y)) with the class-conditional
guide, or classifier-free guidance, D = D(x | ∅) + w (D(x | y) − D(x | ∅)) with the null label
∅ the network learnt by label dropout. At w = 1 both are the conditional network alone.
"""

from __future__ import annotations

import hashlib
import importlib
from dataclasses import fields
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from spodify.config import EncoderBackend, GuideConfig, SamplerConfig, TrainConfig
from spodify.device import resolve_device
from spodify.diffusion.edm import EDMPrecond
from spodify.diffusion.normalize import AlphaNormalizer
from spodify.diffusion.sampling import autoguided, check_guidance_interval, invert, sample
from spodify.diffusion.targets import NETWORK_TARGETS, check_config_targets, check_target

GUIDANCE_MODES = ("autoguidance", "cfg")  # a conditional run: the guide network, or its own null label
CHECKPOINT_KEY = "spodify"
SAMPLER_KEYS = tuple(f.name for f in fields(SamplerConfig))  # num_steps, sigma_min, …, S_noise


def build_network(model_cfg: dict, d: int, key: str = "model", where: str = "config") -> nn.Module:
    """The raw network F named by a model config's `_target_`, built with `d` and the other keys.

    Training builds it with `hydra.utils.instantiate(model_cfg, d=d)`; this is the same call for
    a flat config, without Hydra, so a checkpoint loads with torch only (tests/test_module.py
    holds the two to the same weights). The `_target_` must be one of `NETWORK_TARGETS`: anything
    else is refused before it is imported (`key` and `where` name it in the error).
    """
    target = check_target(model_cfg.get("_target_"), f"{key}._target_", NETWORK_TARGETS, where)
    kwargs = {k: v for k, v in dict(model_cfg).items() if k != "_target_"}
    module_name, _, cls_name = target.rpartition(".")
    return getattr(importlib.import_module(module_name), cls_name)(d=int(d), **kwargs)


def sampler_kwargs(sampler: Any) -> dict[str, Any]:
    """The sampler settings `sample` takes, from a sampler config node or dict."""
    return {k: sampler[k] for k in SAMPLER_KEYS if k in sampler}


def guidance_of(cfg: Any) -> tuple[float, tuple[float, float]]:
    """A training config's autoguidance weight and σ interval: (guide.weight, (guide.sigma_lo, guide.sigma_hi)),
    GuideConfig's defaults for a missing key; weight 1 (the main network alone) without guide.enabled."""
    g = cfg.get("guide") or {}
    interval = (float(g.get("sigma_lo", GuideConfig.sigma_lo)), float(g.get("sigma_hi", GuideConfig.sigma_hi)))
    return (float(g.get("weight", GuideConfig.weight)) if g.get("enabled") else 1.0), interval


def trains_on_projected(cfg: Any) -> bool:
    """train_rows=all (TrainConfig's default): a run also trains on the shapes projected onto the basis."""
    return str(cfg.get("train_rows", TrainConfig.train_rows)) == "all"


def last_checkpoint(run_dir: str | Path) -> Path:
    """Where a training run keeps its latest checkpoint: <run_dir>/checkpoints/last.ckpt (it may not exist yet)."""
    return Path(run_dir) / "checkpoints" / "last.ckpt"


def load_checkpoint(path: str | Path) -> dict:
    """A Lightning checkpoint read with torch only (plain data, no pickled objects).

    Every `_target_` in the configs it carries (the "spodify" entry's and the hyper-parameters')
    must be on the allow-list (`spodify.diffusion.targets`): a checkpoint naming other code is
    refused here, before anything builds from it. EncoderBackend is the one enum a run's config carries."""
    with torch.serialization.safe_globals([EncoderBackend]):
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if ckpt.get(CHECKPOINT_KEY) is None:
        raise ValueError(f"{path} is not a SpoDify checkpoint (no '{CHECKPOINT_KEY}' entry)")
    check_checkpoint_targets(ckpt, f"checkpoint {path}")
    return ckpt


def check_checkpoint_targets(ckpt: dict, where: str) -> None:
    """Refuse a checkpoint whose stored configs name a `_target_` outside the allow-list."""
    check_config_targets((ckpt.get(CHECKPOINT_KEY) or {}).get("config"), where)
    check_config_targets((ckpt.get("hyper_parameters") or {}).get("cfg"), where)


def check_artifact_hash(info: dict, artifact_dir: str | Path, artifact_hash: str, ckpt_path: str | Path | None = None) -> None:
    """Raise ValueError if a checkpoint's artifact is not the one at hand (different content hash)."""
    if info.get("artifact_hash") != artifact_hash:
        where = f"checkpoint {ckpt_path}" if ckpt_path else "the checkpoint"
        raise ValueError(
            f"{where} was trained on the spectral artifact {info.get('artifact_dir')} "
            f"(content hash {info.get('artifact_hash')}), but the artifact now in use is {artifact_dir} "
            f"(content hash {artifact_hash}). Its α statistics and basis would not match: use the original "
            f"artifact (pass its directory) or train a new run."
        )


class Labelled(nn.Module):
    """A preconditioned network with its class labels fixed: D(x; σ) = net(x, σ, labels), a denoiser any
    solver (or `autoguided`) takes. labels: (B,) int64, one per row of the batch it will be called on."""

    def __init__(self, net: nn.Module, labels: Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("labels", labels.to(torch.long), persistent=False)

    def forward(self, x: Tensor, sigma: Tensor) -> Tensor:
        return self.net(x, sigma, self.labels)


def num_classes_of(net: Optional[nn.Module]) -> int:
    """The number of categories of an EDMPrecond or raw network (0: unconditional, or None)."""
    inner = getattr(net, "model", net)
    return int(getattr(inner, "num_classes", 0) or 0)


class Generator:
    """Samples α with a preconditioned network D(x; σ) and denormalises them.

    net: the EDMPrecond to sample from (the EMA network of a run); normalizer: α ↔ α̂;
    sampler: default sampler settings (a run's `sampler` config), overridable per call;
    info: the checkpoint facts (artifact path and hash, σ_data, d, config);
    guide: the weaker EDMPrecond of autoguidance (None: no guidance), guidance: its weight w,
    guidance_interval: the σ range (lo, hi) where it applies (the run's guide.sigma_lo/hi).
    """

    def __init__(self, net: EDMPrecond, normalizer: AlphaNormalizer, sampler: Optional[dict] = None, info: Optional[dict] = None,
                 guide: Optional[EDMPrecond] = None, guidance: float = 1.0,
                 guidance_interval: tuple[float, float] = (0.0, float("inf"))) -> None:
        self.net = net
        self.normalizer = normalizer
        self.sampler = sampler_kwargs(sampler or {})
        self.info = dict(info or {})
        self.guide = guide
        self.guidance_interval = tuple(float(v) for v in guidance_interval)
        self.num_classes = num_classes_of(net)
        mode = str(((self.info.get("config") or {}).get("conditioning") or {}).get("guidance", "auto"))
        self.guidance_mode = mode if mode in GUIDANCE_MODES else ("autoguidance" if guide is not None or not self.num_classes else "cfg")
        self.guidance = float(guidance) if guide is not None or self.num_classes else 1.0

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "auto") -> "Generator":
        """The EMA network (or the trained one, for a run without EMA) of a SpoDify checkpoint."""
        ckpt = load_checkpoint(path)
        info = ckpt[CHECKPOINT_KEY]
        cfg = info.get("config") or ckpt["hyper_parameters"]["cfg"]
        net = EDMPrecond(build_network(cfg["model"], int(cfg["d"]), "model", f"checkpoint {path}"), sigma_data=float(info["sigma_data"]))
        state = ckpt["state_dict"]
        prefix = "net_ema." if any(k.startswith("net_ema.") for k in state) else "net."
        net.load_state_dict({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})
        guide = None
        weight, interval = guidance_of(cfg)
        guide_cfg = cfg.get("guide") or {}
        if guide_cfg.get("enabled"):
            guide = EDMPrecond(build_network(guide_cfg["model"], int(cfg["d"]), "guide.model", f"checkpoint {path}"),
                               sigma_data=float(info["sigma_data"]))
            gprefix = "guide_ema." if any(k.startswith("guide_ema.") for k in state) else "guide."
            guide.load_state_dict({k[len(gprefix):]: v for k, v in state.items() if k.startswith(gprefix)})
        normalizer = AlphaNormalizer(np.asarray(info["alpha_min"], dtype=np.float64), np.asarray(info["alpha_max"], dtype=np.float64))
        gen = cls(net, normalizer, cfg.get("sampler"), dict(info, checkpoint=str(path)), guide=guide, guidance=weight,
                  guidance_interval=interval)
        return gen.to(resolve_device(device))

    def to(self, device: str | torch.device) -> "Generator":
        self.net.to(device).eval()
        if self.guide is not None:
            self.guide.to(device).eval()
        return self

    def set_guidance(self, weight: Optional[float], interval: Optional[Sequence[float]] = None,
                     mode: Optional[str] = None) -> "Generator":
        """Use guidance weight `weight` (None: keep the run's; 1: the main network alone), the σ interval
        [lo, hi] where it applies (None: keep the run's) and, for a conditional run, the guidance `mode`
        (autoguidance | cfg; None: keep the run's) from now on."""
        if mode is not None:
            if mode not in GUIDANCE_MODES:
                raise ValueError(f"guidance mode must be one of {GUIDANCE_MODES}, got {mode!r}")
            if mode == "cfg" and not self.num_classes:
                raise ValueError("guidance_mode=cfg needs a class-conditional run (this one has no class labels)")
            self.guidance_mode = mode
        if interval is not None:
            self.guidance_interval = check_guidance_interval(*interval)
        if weight is not None:
            probe = torch.zeros(1, dtype=torch.long, device=self.device) if self.num_classes else None
            self.denoiser(weight, probe)  # raises if there is nothing to guide with
            self.guidance = float(weight)
        return self

    @property
    def categories(self) -> list[str]:
        """The category names of a conditional run (label k is categories[k]); [] for an unconditional one."""
        return list(self.info.get("categories") or []) if self.num_classes else []

    def category_index(self, name_or_index: str | int) -> int:
        """The label of a category by name or index (ValueError naming the choices)."""
        cats = self.categories or [str(k) for k in range(self.num_classes)]
        key = str(name_or_index)
        if key in cats:
            return cats.index(key)
        if key.lstrip("-").isdigit() and 0 <= int(key) < len(cats):
            return int(key)
        raise ValueError(f"unknown category {name_or_index!r}; this run's categories are {', '.join(cats) or 'none (unconditional)'}")

    def mixture_labels(self, n: int, seed: int = 0) -> Tensor:
        """n labels drawn (seeded) in the training data's proportions (`category_counts`; uniform without them)."""
        counts = self.info.get("category_counts") or [1] * self.num_classes
        p = torch.as_tensor(counts, dtype=torch.float64)
        g = torch.Generator().manual_seed(int(seed))
        return torch.multinomial(p / p.sum(), int(n), replacement=True, generator=g)

    def denoiser(self, guidance: Optional[float] = None, class_labels: Optional[Tensor] = None):
        """D(x; σ) to sample: the network, or the guided pair at weight `guidance` (None: the run's).

        Unconditional: autoguidance with the guide. Conditional (class_labels (B,)): the network at those
        labels, guided by the class-conditional guide (guidance_mode autoguidance) or by its own null
        label (cfg)."""
        w = self.guidance if guidance is None else float(guidance)
        if self.num_classes and class_labels is None:
            raise ValueError("a class-conditional generator needs class_labels (see mixture_labels)")
        if not self.num_classes and class_labels is not None:
            raise ValueError("class_labels given to an unconditional generator")
        if class_labels is None:
            if w == 1.0:
                return self.net
            if self.guide is None:
                raise ValueError(f"guidance={w} needs a guide network: this run was trained without one (guide.enabled=false)")
            return autoguided(self.net, self.guide, w, *self.guidance_interval)
        labels = torch.as_tensor(class_labels, dtype=torch.long, device=self.device).reshape(-1)
        main = Labelled(self.net, labels)
        if w == 1.0:
            return main
        if self.guidance_mode == "cfg":
            other = Labelled(self.net, torch.full_like(labels, self.num_classes))
        elif self.guide is None:
            raise ValueError(f"guidance={w} with guidance_mode=autoguidance needs a guide network: this run has none "
                             f"(use guidance_mode=cfg, classifier-free guidance with the null label)")
        else:
            other = Labelled(self.guide, labels)
        return autoguided(main, other, w, *self.guidance_interval)

    def _labels_for(self, class_labels, n: int) -> Optional[Tensor]:
        """Labels for n rows: None for an unconditional run; an int or a name for all rows; a sequence; None: the mixture."""
        if not self.num_classes:
            if class_labels is not None:
                raise ValueError("class_labels given to an unconditional generator")
            return None
        if class_labels is None:
            return self.mixture_labels(n)
        if isinstance(class_labels, (int, str)):
            return torch.full((n,), self.category_index(class_labels), dtype=torch.long)
        labels = torch.as_tensor(class_labels, dtype=torch.long).reshape(-1)
        if labels.numel() != n:
            raise ValueError(f"{labels.numel()} class labels for {n} latents")
        return labels

    @property
    def d(self) -> int:
        return int(self.normalizer.alpha_min.shape[0])

    @property
    def device(self) -> torch.device:
        return self.net.sigma_data.device

    @property
    def sigma_data(self) -> float:
        return float(self.net.sigma_data)

    @property
    def config(self) -> dict:
        """The run's training config (empty for a generator built by hand)."""
        return self.info.get("config") or {}

    def weights_digest(self) -> str:
        """sha256 (hex, 16 chars) of everything sampling reads besides the latents and sampler
        settings: every tensor of the network and the guide (names, shapes, dtypes, bytes), the α
        statistics and σ_data. Two generators with the same digest sample the same α."""
        h = hashlib.sha256()
        for tag, net in (("net", self.net), ("guide", self.guide)):
            if net is None:
                continue
            for name, t in sorted(net.state_dict().items()):
                t = t.detach().cpu().contiguous()
                h.update(f"{tag}.{name}:{tuple(t.shape)}:{t.dtype}".encode())
                h.update(t.view(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        for arr in (self.normalizer.alpha_min, self.normalizer.alpha_max):
            h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
        h.update(repr(self.sigma_data).encode())
        return h.hexdigest()[:16]

    @property
    def trains_on_projected(self) -> bool:
        """train_rows=all: the run also trained on the unselected shapes projected onto the basis."""
        return trains_on_projected(self.config)

    @torch.no_grad()
    def sample_alpha(self, latents: Tensor, progress: bool = False, guidance: Optional[float] = None, class_labels: Any = None,
                     **sampler_overrides: Any) -> np.ndarray:
        """Latents (B, d) standard normal → denormalised α (B, d) float64 numpy.

        guidance: the guidance weight (None: the run's `guide.weight`, or 1 without a guide);
        class_labels (a conditional run): one label or category name for every row, (B,) labels, or
        None (drawn in the training proportions, `mixture_labels`).
        """
        labels = self._labels_for(class_labels, latents.shape[0])
        kw = dict(self.sampler, **sampler_overrides)
        nets = [n for n in (self.net, self.guide) if n is not None]
        was_training = [n.training for n in nets]
        for n in nets:
            n.eval()
        try:
            x = sample(self.denoiser(guidance, labels), latents.to(self.device), progress=progress, **kw)
        finally:
            for n, t in zip(nets, was_training):
                n.train(t)
        return self.normalizer.denormalize(x.cpu().numpy())

    @torch.no_grad()
    def invert_alpha(self, alpha: np.ndarray, progress: bool = False, guidance: Optional[float] = None, class_labels: Any = None,
                     **sampler_overrides: Any) -> Tensor:
        """α (B, d) → latents (B, d) float64 on the CPU, by running the ODE upwards (`invert`) with
        the denoiser `sample_alpha` uses (the same guidance and labels), so the two are each other's inverse."""
        kw = dict(self.sampler, **sampler_overrides)
        kw = {k: kw[k] for k in ("num_steps", "sigma_min", "sigma_max", "rho") if k in kw}
        y = torch.as_tensor(self.normalizer.normalize(alpha), dtype=torch.float32, device=self.device)
        labels = self._labels_for(class_labels, y.shape[0])
        return invert(self.denoiser(guidance, labels), y, progress=progress, **kw).cpu()


__all__ = ["Generator", "GUIDANCE_MODES", "Labelled", "num_classes_of", "CHECKPOINT_KEY", "build_network", "check_artifact_hash",
           "check_checkpoint_targets", "guidance_of", "last_checkpoint", "load_checkpoint", "sampler_kwargs", "trains_on_projected"]
