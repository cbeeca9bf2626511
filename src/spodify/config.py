"""Structured configs: the schema that Hydra's YAML in `conf/` is merged into.

A typo in a key or a wrong type fails at start-up with OmegaConf's error naming the
key. `loss.lambda` is spelled as in the paper; since `lambda` is a Python keyword the
loss schema is built without generated methods (read it as `cfg.loss["lambda"]`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any, Optional, Sequence

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class DataConfig:
    """Where shapes come from and how they are split.

    source: procedural | folder | shapenet | modelnet
    family: procedural family (chairs | airplanes), ignored otherwise
    root: folder / ShapeNetCore / ModelNet root for the non-procedural sources
    categories: ShapeNet synset ids or ModelNet class names to keep (empty: all)
    split: ModelNet split: train | test | all
    validation_fraction: share of the shapes held out as validation references (choosing
      settings, training previews): in neither the basis nor training
    test_fraction: share held out as test references (the reported tables): in neither the
      basis nor training. Both are drawn from one seeded permutation of the shapes, validation
      first (spodify.pipeline.prepare.split_ids)
    select: which of the remaining (training) shapes fit the basis: all | random | cluster;
      the rest of them are the projected split
    select_n: how many to select for random / cluster; null: min(DEFAULT_SELECT_N = 1000, the
      paper's n, every training candidate), so a preset follows data.num_shapes; a number larger
      than the candidates fails at start-up (`validate_config`)
    select_points, select_eigenpairs, select_bandwidth: select=cluster's points per shape P, the
      diffusion map's eigenpairs k, and its kernel bandwidth ε (a number, "knn" or "median");
      the defaults are spodify.selection's (tests/test_cache_keys.py holds them equal)
    """

    name: str = "chairs"
    source: str = "procedural"
    family: str = "chairs"
    num_shapes: int = 1000
    seed: int = 0
    root: Optional[str] = None
    categories: list[str] = field(default_factory=list)
    split: str = "all"
    max_shapes: Optional[int] = None
    validation_fraction: float = 0.1
    test_fraction: float = 0.1
    select: str = "all"
    select_n: Optional[int] = None
    select_points: int = 2048
    select_eigenpairs: int = 64
    select_bandwidth: Any = "knn"


class EncoderBackend(str, Enum):
    """Where encoding and the SVD run (a str, so `cfg.backend == "dask"` holds)."""

    local = "local"
    dask = "dask"


@dataclass
class EncoderConfig:
    """The learning-free encoder: normalise → SDF → limiter → DWT low-pass → store → SVD.

    resolution: R, the SDF grid is R³ cell centres over [-0.5, 0.5]³
    pad: margin in normalised units between the shape's bounding box and the cube
    limiter: tanh | clip | none; tanh_scale is k in g(f) = ½ tanh(k f) − ½; clip_value for clip
    wavelet / wavelet_mode: PyWavelets name and boundary mode of the one-level DWT
    max_rank: cap on the number of singular vectors kept
    workers: parallel encoding processes (0: in this process); with backend=dask and no
      scheduler, the number of LocalCluster worker processes
    backend: local (processes on this machine) | dask (encoding and SVD as Dask tasks)
    scheduler: backend=dask: a scheduler address (tcp://host:8786) or scheduler file (.json);
      null starts a LocalCluster. The store (paths.cache_dir) must be shared with the workers.
    pictures: write basis / α-space PNGs with every artifact
    """

    resolution: int = 64
    pad: float = 0.05
    limiter: str = "tanh"
    tanh_scale: float = 1.0
    clip_value: float = 0.1
    wavelet: str = "coif1"
    wavelet_mode: str = "symmetric"
    max_rank: int = 1000
    workers: int = 2
    backend: EncoderBackend = EncoderBackend.local  # a misspelt value fails at start-up, naming the choices
    scheduler: Optional[str] = None
    pictures: bool = True


@dataclass
class PathsConfig:
    cache_dir: str = ".cache"


def _keyword_dataclass(name: str, fields: dict[str, tuple[type, Any]], doc: str) -> type:
    """A dataclass whose field names may be Python keywords (no generated __init__)."""
    ns: dict[str, Any] = {"__annotations__": {k: t for k, (t, _) in fields.items()}, "__doc__": doc}
    ns.update({k: v for k, (_, v) in fields.items()})
    return dataclass(type(name, (), ns), init=False, repr=False, eq=False)


LossConfig = _keyword_dataclass(
    "LossConfig",
    {
        "lambda": (float, 0.3),
        "basis_mode": (str, "closed_form"),
        "P_mean": (float, -1.2),
        "P_std": (float, 1.2),
    },
    "L = (1 − λ) L_α + λ L_C; basis_mode closed_form | materialize; ln σ ~ N(P_mean, P_std²).",
)


@dataclass
class ModelConfig:
    """Residual MLP denoiser F(c_in x, c_noise); instantiated with `d` by `_target_`.

    width/depth of the residual trunk, emb_dim of the noise embedding, mlp_ratio for
    each block's hidden width, embedding fourier | positional of c_noise.
    """

    _target_: str = "spodify.diffusion.denoiser.MLPDenoiser"
    width: int = 768
    depth: int = 2
    emb_dim: int = 256
    mlp_ratio: float = 1.0
    dropout: float = 0.0
    embedding: str = "fourier"
    fourier_scale: float = 1.0


def _guide_network() -> ModelConfig:
    return ModelConfig(width=128, depth=2, emb_dim=64)  # model=mlp_small's sizes: 0.24M parameters at d = 512


@dataclass
class GuideConfig:
    """Autoguidance (Karras et al. 2024, "Guiding a diffusion model with a bad version of itself").

    enabled: train a weaker denoiser beside the main one, in the same run, on the same batches
      (its own AdamW at optim.lr, its own EMA with the profile of ema.*); generation then samples
      D = D_guide + weight (D_main − D_guide), pushing each step away from where the weaker
      network puts its mass (the blends between training shapes) towards where the main one is sure;
    weight: the guidance weight w generation uses (1: the main network alone, the guide unused);
      generate.py / evaluate.py `guidance=` overrides it;
    sigma_lo, sigma_hi: the noise levels σ (in α̂ units) where guidance applies, the main network
      alone outside (Kynkäänniemi et al. 2024);
    model: the guide's network by `_target_` (default: model=mlp_small's sizes, 0.24M parameters).

    The defaults (on, w = 3 for σ ≤ 1) are measured in docs/generator.md ("Session 6"): on the
    embedded chairs, one run, they raise single-component samples from 19.5 % to 39 % and lower
    1-NNA from 71 % to 62 % against the same network unguided.
    """

    enabled: bool = True
    weight: float = 3.0
    sigma_lo: float = 0.0
    sigma_hi: float = 1.0
    model: ModelConfig = field(default_factory=_guide_network)


@dataclass
class OptimConfig:
    """The optimizer, built by `_target_` as a partial that the module calls with the network's
    parameters (`spodify.training.module.instantiate_parts`): lr, weight_decay, betas, fused are
    its arguments; warmup_steps (a linear learning-rate warm-up), decay_steps (a linear decay to 0
    over the last steps of trainer.max_steps) and grad_clip (the global gradient norm, folded into
    fused AdamW) are the module's."""

    _target_: str = "torch.optim.AdamW"
    _partial_: bool = True
    lr: float = 5e-4
    weight_decay: float = 0.0
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    warmup_steps: int = 0
    decay_steps: int = 0
    grad_clip: float = 1.0
    fused: bool = True


@dataclass
class EMAConfig:
    """EMA of the weights (used for validation, previews and sampling), for the main network and
    the guide alike.

    gamma: the power-function profile of EDM2 (Karras et al. 2024, "Analyzing and improving the
      training dynamics of diffusion models"): after T steps the EMA is the average of the
      iterates θ_τ weighted ∝ τ^γ — a window that grows with the run (relative width
      σ_rel = √((γ+1)/((γ+2)²(γ+3))), 0.19 at γ = 2), so it means the same at any max_steps.
      The default γ = 2 is measured in docs/generator.md ("Session 7"): with autoguidance it
      raised single-component chairs from 39 % to ~55 % against decay 0.999. null: the
      exponential profile below;
    decay: β of the exponential profile (gamma null), θ_ema ← β θ_ema + (1 − β) θ;
    warmup: (exponential) decay_t = min(decay, (1 + t)/(10 + t)), so short runs still average sensibly;
    update_every: update every k steps (exponential: with decay^k; power: the exact β over k steps).
    """

    gamma: Optional[float] = 2.0
    decay: float = 0.999
    enabled: bool = True
    warmup: bool = True
    update_every: int = 1


@dataclass
class SamplerConfig:
    num_steps: int = 64
    sigma_min: float = 0.002
    sigma_max: float = 80.0
    rho: float = 5.0
    S_churn: float = 0.0
    S_min: float = 0.0
    S_max: float = float("inf")
    S_noise: float = 1.0


@dataclass
class TrainerConfig:
    """Keyword arguments of lightning.Trainer: conf/trainer/ picks a set (default: these,
    ddp: several devices or nodes); any other Trainer argument: +trainer.<key>=<value>.

    max_steps: the paper trains 100k; 40k trains the default (batch 64, with the guide) in
      25.5 min at two threads on our 2-core CPU (27.4 it/s; docs/results.md);
    val_check_interval: in optimiser steps (check_val_every_n_epoch is None);
    gradient_clip_val: None leaves the clipping to optim.grad_clip (folded into fused AdamW);
    enable_model_summary: off (the log names the denoiser and its parameters).
    """

    accelerator: str = "auto"
    devices: Any = 1
    strategy: Any = "auto"
    num_nodes: int = 1
    precision: Any = "32-true"
    max_steps: int = 40_000
    max_epochs: int = -1
    max_time: Any = None
    val_check_interval: Any = 2000
    check_val_every_n_epoch: Optional[int] = None
    limit_val_batches: Any = None
    num_sanity_val_steps: int = 0
    accumulate_grad_batches: int = 1
    gradient_clip_val: Optional[float] = None
    enable_progress_bar: bool = True
    enable_checkpointing: bool = True
    enable_model_summary: bool = False
    deterministic: Any = False
    fast_dev_run: Any = False
    profiler: Optional[str] = None
    sync_batchnorm: bool = False


@dataclass
class MonitorConfig:
    """What TensorBoard gets besides the losses."""

    preview_every_n_steps: int = 2000
    num_preview_samples: int = 8
    preview_sampler_steps: int = 32
    log_every_n_steps: int = 50
    sigma_bins: int = 6
    preview_meshes: int = 2
    preview_points: int = 2048
    preview_references: int = 64
    progress_refresh_rate: int = 50


@dataclass
class TrainConfig:
    """train.py. artifact_dir: use this artifact instead of building one from data+encoder;
    data_on_device: keep α̂ on the device and index batches (false: a torch DataLoader);
    batch_size: rows per optimiser step (per device under DDP); 64 is measured in
      docs/generator.md ("Session 7"): against 32 it costs 23 % in it/s on a 2-core CPU and
      raised single-component chairs from 54 % to 62.5 % (1-NNA 65 → 58.5 %) at 40k steps;
    ckpt_path: "last" (<run dir>/checkpoints/last.ckpt) or a path, to resume;
    keep_checkpoints: also keep every checkpoint_every_n_steps checkpoint as
      checkpoints/step_NNNNNN.ckpt (~69 MB each at the default model), the snapshots
      `python scripts/average_snapshots.py` averages into another EMA profile after training;
    compile: torch.compile the denoiser; num_threads: torch threads (None: torch's default);
    train_rows: fit (the basis's fit shapes) | all (also the shapes projected onto the basis
    without fitting it, data.select=random|cluster; never the held-out ones);
    alpha_normalization: minmax (the paper's, per dimension to [-3, 3]) | standard | global
    (one scale: keeps the spectrum, see spodify.diffusion.normalize);
    trainer: keyword arguments of lightning.Trainer (TrainerConfig).
    """

    d: int = 512
    train_rows: str = "all"
    alpha_normalization: str = "minmax"
    seed: int = 0
    batch_size: int = 64
    num_workers: int = 0
    ckpt_path: Optional[str] = None
    artifact_dir: Optional[str] = None
    data_on_device: bool = True
    checkpoint_every_n_steps: int = 5000
    keep_checkpoints: bool = False
    compile: bool = False
    num_threads: Optional[int] = None
    data: DataConfig = field(default_factory=DataConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)
    loss: LossConfig = field(default_factory=LossConfig)  # type: ignore[valid-type]
    model: ModelConfig = field(default_factory=ModelConfig)
    guide: GuideConfig = field(default_factory=GuideConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    ema: EMAConfig = field(default_factory=EMAConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)


@dataclass
class GenerateConfig:
    """generate.py: mode sample | interpolate | reconstruct."""

    mode: str = "sample"
    baseline: Optional[str] = None  # gaussian | oracle: draw from a baseline instead of a model
    run_dir: Optional[str] = None
    ckpt: str = "last"
    artifact_dir: Optional[str] = None
    out_dir: Optional[str] = None
    num_samples: int = 16
    batch_size: int = 64
    seed: int = 0
    d: int = 512
    inputs: Optional[str] = None
    max_shapes: Optional[int] = None  # mode=reconstruct: at most this many shapes per split (None: all)
    n_points: int = 100_000  # mode=reconstruct: surface samples per mesh for the Chamfer distance
    interpolate_ids: list[str] = field(default_factory=list)
    interpolate_steps: int = 8
    interpolate_space: str = "latent"
    mesh_format: str = "obj"
    gallery_max: int = 16
    device: str = "auto"
    progress: bool = True
    guidance: Optional[float] = None  # autoguidance weight (null: the run's guide.weight; 1: no guidance)
    guidance_interval: Optional[list[float]] = None  # [lo, hi]: σ where it applies (null: the run's guide.sigma_lo/hi)
    data: DataConfig = field(default_factory=DataConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)


SELECTED_GROUPS = ("experiment", "trainer")  # in train.yaml's defaults list: `experiment=x`, `trainer=ddp`


def check_group_overrides(args: Sequence[str]) -> None:
    """Stop with a plain message on `+experiment=x` or `+trainer=x` (the spelling before both
    groups were in train.yaml's defaults list), which Hydra refuses with "Multiple values for …".

    `+experiment=[a,b]` (a list) still composes and passes; `+trainer.<key>=v` adds a key as always.
    """
    for arg in args:
        group, eq, value = arg.partition("=")
        if eq and group.startswith("+") and not group.startswith("++") and group[1:] in SELECTED_GROUPS and not value.startswith("["):
            raise SystemExit(f"{arg}: '{group[1:]}' is in train.yaml's defaults list, so drop the '+': {arg[1:]}")


def register_configs() -> None:
    """Register the schemas with Hydra's ConfigStore (called by the entry scripts)."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="generate_schema", node=GenerateConfig)


__all__ = [
    "DataConfig",
    "EncoderConfig",
    "EncoderBackend",
    "PathsConfig",
    "LossConfig",
    "ModelConfig",
    "GuideConfig",
    "OptimConfig",
    "EMAConfig",
    "SamplerConfig",
    "MonitorConfig",
    "TrainerConfig",
    "TrainConfig",
    "GenerateConfig",
    "register_configs",
    "check_group_overrides",
    "training_candidates",
    "fit_count",
    "MISSING",
]


# --------------------------------------------------------------------- start-up validation

DATA_SOURCES = ("procedural", "folder", "shapenet", "modelnet")
SELECT_MODES = ("all", "random", "cluster")
MODELNET_SPLITS = ("train", "test", "all")
BASIS_MODES = ("closed_form", "materialize")
EMBEDDINGS = ("fourier", "positional")
GENERATE_MODES = ("sample", "interpolate", "reconstruct")
TRAIN_ROWS = ("fit", "all")  # SpectralDataModule(train_rows=…): the fit shapes | every shape not held out
FAMILIES = ("chairs", "airplanes")  # spodify.data.procedural
LIMITERS = ("tanh", "clip", "none")  # spodify.encoder.limiter
ALPHA_NORMALIZATIONS = ("minmax", "standard", "global")  # spodify.diffusion.normalize
BASELINES = ("oracle", "gaussian")  # spodify.baselines
BASELINE_GENERATORS = (None, *BASELINES)  # generate.py baseline=…
INTERPOLATE_SPACES = ("latent", "alpha")
MESH_FORMATS = ("obj", "ply", "stl", "off", "glb")
NORMALIZATIONS = ("unit_cube", "unit_sphere")
EVALUATE_SPLITS = ("test", "validation")  # evaluate.py split=…: the artifact's reference splits
EMD_METHODS = ("auction", "exact", "sinkhorn")  # spodify.metrics.pairwise_emd
MIN_RESOLUTION = 8  # below this the one-level low-pass block is a handful of voxels
DEFAULT_SELECT_N = 1000  # data.select_n=null with select=random|cluster: the paper's n (or every candidate, if fewer)


def training_candidates(num_shapes: int, validation_fraction: float, test_fraction: float) -> int:
    """Of `num_shapes` shapes, how many are left to fit the basis (and train on) after the
    validation and test splits.

    The one place that counts them: `spodify.pipeline.prepare.split_ids` holds out
    round(validation_fraction · n) + round(test_fraction · n) shapes, `validate_config` checks
    select_n and d against the rest before any mesh is encoded (meshes that fail to encode only
    lower the count).
    """
    n = int(num_shapes)
    return n - int(round(float(validation_fraction) * n)) - int(round(float(test_fraction) * n))


def _fractions(data: Any) -> tuple[float, float]:
    """(data.validation_fraction, data.test_fraction), 0 where unset."""
    return float(cfg_value(data, "validation_fraction", 0.0)), float(cfg_value(data, "test_fraction", 0.0))


def _held_out_words(vf: float, tf: float, held: int) -> str:
    return f"data.validation_fraction={vf} and data.test_fraction={tf} hold out {held}"


def known_num_shapes(data: Any) -> Optional[int]:
    """The number of source shapes a DataConfig gives, when it is known without listing files
    (procedural data: num_shapes, capped by max_shapes); None for the mesh-folder sources."""
    if cfg_value(data, "source") != "procedural":
        return None
    n, cap = cfg_value(data, "num_shapes"), cfg_value(data, "max_shapes")
    if not isinstance(n, int) or isinstance(n, bool):
        return None
    return min(n, int(cap)) if isinstance(cap, int) and not isinstance(cap, bool) and cap > 0 else n


def fit_count(data: Any, n_candidates: int) -> int:
    """How many of `n_candidates` training candidates fit the basis: all of them (select=all),
    data.select_n (random | cluster), or with select_n null min(DEFAULT_SELECT_N, n_candidates).
    An explicit select_n is returned as given, even above n_candidates (validate_config says so)."""
    if cfg_value(data, "select", "all") == "all":
        return int(n_candidates)
    n = cfg_value(data, "select_n")
    return min(DEFAULT_SELECT_N, int(n_candidates)) if n is None else int(n)


def select_n_problem(data: Any, n_shapes: int) -> Optional[str]:
    """The sentence saying why data.select_n cannot be met with `n_shapes` source shapes, or None."""
    if cfg_value(data, "select", "all") == "all":
        return None
    vf, tf = _fractions(data)
    n_cand = training_candidates(n_shapes, vf, tf)
    n = cfg_value(data, "select_n")
    if n is None or int(n) <= n_cand:
        return None
    return (f"data.select_n={n} exceeds the {n_cand} training candidates ({n_shapes} shapes, "
            f"{_held_out_words(vf, tf, n_shapes - n_cand)}): set data.select_n <= {n_cand}, or data.select_n=null "
            f"(min({DEFAULT_SELECT_N}, every candidate)), or raise data.num_shapes")


def d_fit_problem(d: int, data: Any, encoder: Any, n_shapes: int) -> Optional[str]:
    """The sentence saying why d cannot fit the basis of `n_shapes` source shapes, or None.

    The basis rank is at most min(fit_count, encoder.max_rank) (`spodify.pipeline.prepare.fit_rank_bound`).
    """
    vf, tf = _fractions(data)
    n_cand = training_candidates(n_shapes, vf, tf)
    n_fit = min(fit_count(data, n_cand), n_cand)
    max_rank = int(cfg_value(encoder, "max_rank", DEFAULT_SELECT_N))
    bound = max(0, min(n_fit, max_rank))
    d = int(d)
    if d <= bound:
        return None
    why = f"data '{cfg_value(data, 'name', '?')}' has {n_shapes} shapes; {_held_out_words(vf, tf, n_shapes - n_cand)}"
    select, select_n = cfg_value(data, "select", "all"), cfg_value(data, "select_n")
    if d > max_rank:
        fix = f"raise encoder.max_rank to >= {d}"
    elif select != "all" and select_n is not None and int(select_n) < d:
        fix = f"raise data.select_n to >= {d}"
    elif select != "all" and select_n is None and d > DEFAULT_SELECT_N:
        fix = f"set data.select_n >= {d} (null selects at most {DEFAULT_SELECT_N})"
    elif cfg_value(data, "source") == "procedural":
        need = d
        while training_candidates(need, vf, tf) < d:
            need += 1
        fix = f"set data.num_shapes >= {need}"
    else:
        fix = "add meshes or lower data.validation_fraction / data.test_fraction"
    return (f"d={d} exceeds the largest possible basis rank {bound}: {why}, the basis is fitted on the rest "
            f"(encoder.max_rank={max_rank}). Choose d <= {bound}, or {fix}.")


class ConfigError(ValueError):
    """A composed config with values no run can use; the message lists every bad key."""


def cfg_value(cfg: Any, dotted: str, default: Any = None) -> Any:
    """cfg's value at a dotted key ("data.select"), whether cfg is a DictConfig, a dict or a
    dataclass; `default` where a key on the way is missing or the value is None."""
    node = cfg
    for part in dotted.split("."):
        if node is None:
            return default
        node = node.get(part) if hasattr(node, "get") else getattr(node, part, None)
    return default if node is None else node


def as_dict(cfg: Any) -> dict:
    """A plain dict of a config node (DictConfig resolved, enums as strings), dict or dataclass."""
    if isinstance(cfg, dict):
        return dict(cfg)
    from omegaconf import OmegaConf

    if OmegaConf.is_config(cfg):
        return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)  # type: ignore[return-value]
    return asdict(cfg)


class _Checks:
    def __init__(self, cfg: Any) -> None:
        self.cfg, self.problems = cfg, []

    def has(self, key: str) -> bool:
        head, _, last = key.rpartition(".")
        node = cfg_value(self.cfg, head) if head else self.cfg
        if node is None:
            return False
        try:
            return last in node
        except TypeError:
            return hasattr(node, last)

    def choice(self, key: str, allowed: Any) -> None:
        if self.has(key):
            v = cfg_value(self.cfg, key)
            v = getattr(v, "value", v)  # enums
            if v not in tuple(allowed):
                self.problems.append(f"{key}={v!r} is not one of: {', '.join(map(str, allowed))}")

    def dotted_name(self, key: str) -> None:
        """A `_target_`: an importable-looking module.attribute path (imported when the run builds it)."""
        if self.has(key):
            v = cfg_value(self.cfg, key)
            if not isinstance(v, str) or not all(p.isidentifier() for p in v.split(".")) or "." not in v:
                self.problems.append(f"{key}={v!r} must be a dotted name such as torch.optim.AdamW")

    def number(self, key: str, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
               hi_open: bool = False, optional: bool = False, integer: bool = False) -> None:
        if not self.has(key):
            return
        v = cfg_value(self.cfg, key)
        if v is None and optional:
            return
        kind = "an integer" if integer else "a number"
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not float(v).is_integer()):
            self.problems.append(f"{key}={v!r} must be {kind}")
            return
        bad = (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and (v >= hi if hi_open else v > hi))
        if bad:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            rng = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
            self.problems.append(f"{key}={v!r} is outside the allowed range {rng}")


def _check_data(c: _Checks) -> None:
    c.choice("data.source", DATA_SOURCES)
    if cfg_value(c.cfg, "data.source") == "procedural":
        c.choice("data.family", FAMILIES)
        c.number("data.num_shapes", 1, integer=True)
    c.choice("data.select", SELECT_MODES)
    if cfg_value(c.cfg, "data.select") in ("random", "cluster"):
        c.number("data.select_n", 1, optional=True, integer=True)
    c.number("data.select_points", 1, integer=True)
    c.number("data.select_eigenpairs", 1, integer=True)
    bw = cfg_value(c.cfg, "data.select_bandwidth") if c.has("data.select_bandwidth") else "knn"
    if bw not in ("knn", "median"):
        c.number("data.select_bandwidth", 0.0, lo_open=True)
    c.choice("data.split", MODELNET_SPLITS)
    c.number("data.validation_fraction", 0.0, 1.0, hi_open=True)
    c.number("data.test_fraction", 0.0, 1.0, hi_open=True)
    vf, tf = cfg_value(c.cfg, "data.validation_fraction"), cfg_value(c.cfg, "data.test_fraction")
    if isinstance(vf, (int, float)) and isinstance(tf, (int, float)) and 0 <= vf < 1 and 0 <= tf < 1 and vf + tf >= 1.0:
        c.problems.append(f"data.validation_fraction={vf!r} + data.test_fraction={tf!r} must stay below 1: "
                          f"no shape would be left to fit the basis")
    c.number("data.max_shapes", 1, optional=True, integer=True)
    n = _valid_num_shapes(c)
    if n is not None:  # procedural: the counts are known before any mesh is made
        vf, tf = _fractions(cfg_value(c.cfg, "data"))
        if training_candidates(n, vf, tf) < 1:
            c.problems.append(f"{_held_out_words(vf, tf, n)}: all {n} shapes of data.num_shapes, none is left to fit "
                              f"the basis; lower the fractions or raise data.num_shapes")
        elif (why := select_n_problem(cfg_value(c.cfg, "data"), n)) is not None:
            c.problems.append(why)


def _valid_num_shapes(c: _Checks) -> Optional[int]:
    """known_num_shapes of cfg.data, when the settings the counts depend on are valid themselves
    (their own checks report them otherwise)."""
    data = cfg_value(c.cfg, "data")
    if data is None:
        return None
    n, sel_n = cfg_value(data, "num_shapes"), cfg_value(data, "select_n")
    vf, tf = cfg_value(data, "validation_fraction", 0.0), cfg_value(data, "test_fraction", 0.0)
    if not (_is_number(n) and float(n).is_integer() and n >= 1 and all(_is_number(f) and 0 <= f < 1 for f in (vf, tf))
            and vf + tf < 1):
        return None
    if sel_n is not None and not (_is_number(sel_n) and float(sel_n).is_integer() and sel_n >= 1):
        return None
    return known_num_shapes(data)


def _check_d_fits(c: _Checks) -> None:
    """d against the largest basis rank the data + encoder can give (procedural data, or encoder.max_rank)."""
    d, max_rank = cfg_value(c.cfg, "d"), cfg_value(c.cfg, "encoder.max_rank")
    if not (isinstance(d, int) and isinstance(max_rank, int) and d >= 1 and max_rank >= 1) or isinstance(d, bool):
        return
    n = _valid_num_shapes(c)
    if n is not None and training_candidates(n, *_fractions(cfg_value(c.cfg, "data"))) < 1:
        return  # _check_data says so
    if n is not None:
        why = d_fit_problem(d, cfg_value(c.cfg, "data"), cfg_value(c.cfg, "encoder"), n)
        if why is not None:
            c.problems.append(why)
    elif d > max_rank:
        c.problems.append(f"d={d} exceeds encoder.max_rank={max_rank}, the most singular vectors the basis keeps: "
                          f"choose d <= {max_rank} or raise encoder.max_rank to >= {d}")


def _check_encoder(c: _Checks) -> None:
    import pywt

    c.number("encoder.resolution", MIN_RESOLUTION, integer=True)
    c.number("encoder.pad", 0.0, 0.5, hi_open=True)
    c.choice("encoder.limiter", LIMITERS)
    c.number("encoder.tanh_scale", 0.0, lo_open=True)
    c.number("encoder.clip_value", 0.0, lo_open=True)
    c.choice("encoder.wavelet", pywt.wavelist(kind="discrete"))
    # the decoder's inverse DWT (spodify.encoder.wavelet.idwt_lowpass_torch) has no periodic modes
    c.choice("encoder.wavelet_mode", [m for m in pywt.Modes.modes if m not in ("periodic", "periodization")])
    c.number("encoder.max_rank", 1, integer=True)
    c.number("encoder.workers", 0, integer=True)


def _check_sampler(c: _Checks) -> None:
    c.number("sampler.num_steps", 1, integer=True)
    c.number("sampler.sigma_min", 0.0, lo_open=True)
    c.number("sampler.sigma_max", 0.0, lo_open=True)
    lo, hi = cfg_value(c.cfg, "sampler.sigma_min"), cfg_value(c.cfg, "sampler.sigma_max")
    if isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and 0 < hi <= lo:
        c.problems.append(f"sampler.sigma_max={hi!r} must exceed sampler.sigma_min={lo!r}")
    c.number("sampler.rho", 0.0, lo_open=True)
    c.number("sampler.S_churn", 0.0)
    c.number("sampler.S_noise", 0.0)
    c.number("sampler.S_min", 0.0)
    smin, smax = cfg_value(c.cfg, "sampler.S_min"), cfg_value(c.cfg, "sampler.S_max")
    if _is_number(smin) and _is_number(smax) and smin > smax:
        c.problems.append(f"sampler.S_min={smin!r} must not exceed sampler.S_max={smax!r} (the σ range where S_churn applies)")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_interval(c: _Checks, key: str) -> None:
    """An optional [lo, hi] σ interval (generate / evaluate guidance_interval): two numbers, 0 <= lo <= hi."""
    if not c.has(key) or cfg_value(c.cfg, key) is None:
        return
    v = list(cfg_value(c.cfg, key))
    if len(v) != 2 or not all(_is_number(x) or x in ("inf", float("inf")) for x in v):
        c.problems.append(f"{key}={v!r} must be two noise levels [lo, hi]")
        return
    lo, hi = (float(x) for x in v)
    if lo < 0 or lo > hi:
        c.problems.append(f"{key}={v!r} needs 0 <= lo <= hi (guidance applies for lo <= σ <= hi)")


def _check_train(c: _Checks) -> None:
    c.number("d", 1, integer=True)
    c.choice("train_rows", TRAIN_ROWS)
    c.choice("alpha_normalization", ALPHA_NORMALIZATIONS)
    c.number("batch_size", 1, integer=True)
    c.number("num_workers", 0, integer=True)
    c.number("model.width", 1, integer=True)
    c.number("model.depth", 1, integer=True)
    c.number("model.emb_dim", 1, integer=True)
    c.number("model.mlp_ratio", 0.0, lo_open=True)
    c.number("model.dropout", 0.0, 1.0, hi_open=True)
    c.choice("model.embedding", EMBEDDINGS)
    c.choice("guide.enabled", (True, False))
    c.number("guide.weight", 0.0)
    c.number("guide.sigma_lo", 0.0)
    c.number("guide.sigma_hi", 0.0)
    lo, hi = cfg_value(c.cfg, "guide.sigma_lo"), cfg_value(c.cfg, "guide.sigma_hi")
    if isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and lo > hi:
        c.problems.append(f"guide.sigma_lo={lo!r} must not exceed guide.sigma_hi={hi!r}")
    if cfg_value(c.cfg, "guide.enabled") is True:
        c.number("guide.model.width", 1, integer=True)
        c.number("guide.model.depth", 1, integer=True)
        c.number("guide.model.emb_dim", 1, integer=True)
        c.dotted_name("guide.model._target_")
        gw, gd = cfg_value(c.cfg, "guide.model.width"), cfg_value(c.cfg, "guide.model.depth")
        mw, md = cfg_value(c.cfg, "model.width"), cfg_value(c.cfg, "model.depth")
        if all(isinstance(v, int) and v >= 1 for v in (gw, gd, mw, md)) and gw >= mw and gd >= md:
            c.problems.append(f"guide.model (width {gw}, depth {gd}) is not smaller than model (width {mw}, depth {md}): "
                              f"autoguidance needs a weaker guide; set guide.model.width lower or guide.enabled=false")
    c.number("loss.lambda", 0.0, 1.0)
    c.choice("loss.basis_mode", BASIS_MODES)
    c.number("loss.P_std", 0.0, lo_open=True)
    c.number("optim.lr", 0.0, lo_open=True)
    c.number("optim.weight_decay", 0.0)
    c.number("optim.warmup_steps", 0, integer=True)
    c.number("optim.decay_steps", 0, integer=True)
    c.number("optim.grad_clip", 0.0, optional=True)
    c.choice("optim._partial_", (True,))  # the module calls it with the parameters
    c.dotted_name("optim._target_")
    c.dotted_name("model._target_")
    c.number("ema.decay", 0.0, 1.0, hi_open=True)
    c.number("ema.gamma", 0.0, optional=True)
    c.number("ema.update_every", 1, integer=True)
    c.number("monitor.log_every_n_steps", 1, integer=True)
    c.number("monitor.preview_every_n_steps", 0, integer=True)
    c.number("monitor.num_preview_samples", 1, integer=True)
    c.number("monitor.preview_sampler_steps", 1, integer=True)
    c.number("monitor.sigma_bins", 1, integer=True)
    c.number("checkpoint_every_n_steps", 1, integer=True)
    c.number("trainer.max_steps", -1, integer=True)  # -1: no limit (Lightning's convention)
    c.number("trainer.num_nodes", 1, integer=True)
    c.number("trainer.accumulate_grad_batches", 1, integer=True)
    c.number("trainer.val_check_interval", 0, lo_open=True, optional=True)
    steps, warm, decay = cfg_value(c.cfg, "trainer.max_steps"), cfg_value(c.cfg, "optim.warmup_steps"), cfg_value(c.cfg, "optim.decay_steps")
    if all(isinstance(v, int) for v in (steps, warm, decay)) and decay > 0:
        if steps <= 0:
            c.problems.append(f"optim.decay_steps={decay} needs trainer.max_steps > 0 (the decay ends at max_steps): set both or optim.decay_steps=0")
        elif warm + decay > steps:
            c.problems.append(f"optim.warmup_steps={warm} + optim.decay_steps={decay} exceed trainer.max_steps={steps}: "
                              f"shorten them or raise trainer.max_steps")


def _check_generate(c: _Checks) -> None:
    c.choice("mode", GENERATE_MODES)
    c.choice("baseline", BASELINE_GENERATORS)
    c.number("d", 1, integer=True)
    c.number("num_samples", 1, integer=True)
    c.number("batch_size", 1, integer=True)
    c.number("max_shapes", 1, optional=True, integer=True)
    c.number("n_points", 1, integer=True)
    c.number("interpolate_steps", 2, integer=True)
    c.choice("interpolate_space", INTERPOLATE_SPACES)
    c.choice("mesh_format", MESH_FORMATS)
    c.number("gallery_max", 0, integer=True)
    c.number("guidance", 0.0, optional=True)
    _check_interval(c, "guidance_interval")


def validate_config(cfg: Any, kind: str) -> None:
    """Check a composed config before any work; raise ConfigError naming each bad key.

    kind: "train" (TrainConfig), "generate" (GenerateConfig) or "evaluate"
    (spodify.pipeline.evaluate.EvaluateConfig). Every choice is checked against its allowed
    values and every size or setting against its range, so a typo such as
    encoder.limiter=tanhh or d=0 fails at once, not after encoding a data set.
    Settings whose range depends on another are checked together, each with one sentence
    naming both keys and the fix: data.select_n against the training candidates and d against
    the basis rank (procedural data, known before any encoding; `training_candidates`),
    sampler.sigma_min < sigma_max, S_min <= S_max, guide.sigma_lo <= sigma_hi, the guide smaller
    than the model, optim.warmup_steps + decay_steps <= trainer.max_steps, guidance_interval.
    Keys missing from `cfg` are skipped (a partial config from a test or a script).
    """
    c = _Checks(cfg)
    if kind == "train":
        _check_train(c)
        if not cfg_value(cfg, "artifact_dir"):
            _check_data(c)
            _check_encoder(c)
            _check_d_fits(c)
        _check_sampler(c)
    elif kind == "generate":
        _check_generate(c)
        if cfg_value(cfg, "mode") == "reconstruct":  # the basis is built from data + encoder, inputs= or not
            _check_data(c)
            _check_encoder(c)  # not d: reconstruct clips d to the basis rank and says so
        else:
            _check_sampler(c)
    elif kind == "evaluate":
        c.choice("normalization", NORMALIZATIONS)
        c.choice("split", EVALUATE_SPLITS)
        c.number("n_points", 1, integer=True)
        c.number("num_samples", 1, optional=True, integer=True)
        c.number("max_references", 1, optional=True, integer=True)
        c.number("novelty_train", 0, optional=True, integer=True)
        c.number("chamfer_threads", 1, optional=True, integer=True)
        c.number("workers", 1, optional=True, integer=True)
        c.choice("mesh_format", MESH_FORMATS)
        c.number("guidance", 0.0, optional=True)
        _check_interval(c, "guidance_interval")
        c.choice("emd", (True, False))
        c.choice("emd_method", EMD_METHODS)
        c.number("emd_eps", 0.0, lo_open=True)
    else:
        raise ValueError(f"validate_config: kind must be train, generate or evaluate, got {kind!r}")
    if c.problems:
        raise ConfigError(f"invalid {kind} config:\n  " + "\n  ".join(c.problems))
