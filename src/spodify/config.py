"""Structured configs: every schema and default, the one place (Hydra's YAML in `conf/` is merged into them).

A typo in a key or a wrong type fails at start-up with OmegaConf's error naming the
key. `loss.lambda` is spelled as in the paper; since `lambda` is a Python keyword the
loss schema is built without generated methods (read it as `cfg.loss["lambda"]`).
No Hydra here: `spodify.entry.register_configs` registers these schemas with Hydra's ConfigStore, so
the layers that read a default (`diffusion/`, `metrics/`, …) load no Hydra. The checks of a composed
config's values are in `spodify.validation`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any, Mapping, Optional, Sequence, TypeVar

from omegaconf import MISSING, OmegaConf


@dataclass
class DataConfig:
    """Where shapes come from and how they are split.

    source: procedural | folder | shapenet | modelnet | multi
    family: procedural family (chairs | airplanes | tables), ignored otherwise
    families: source=multi: the procedural families, num_shapes shapes of each, one category each
      (conf/data/multi.yaml: chairs, airplanes, tables)
    roots: source=multi: folders of meshes (searched recursively), one category each, named after
      the folder (a ShapeNet synset folder is labelled by its synset id)
    select_quota: with several categories, how data.select=random|cluster shares the fit rows of
      the one shared basis among them: proportional (each category's share of the training
      candidates, largest remainder; the default) | equal (the same number from each, capped by
      what a category has, the rest shared proportionally) | none (one selection across all shapes,
      blind to the labels). Ignored with one category (the single-family artifacts are unchanged)
    root: folder / ShapeNetCore / ModelNet root for the non-procedural sources
    categories: ShapeNet synset ids or ModelNet class names to keep (empty: all)
    split: ModelNet split: train | test | all
    Category labels: every shape has one (its family, its ShapeNet synset or ModelNet class, a
      folder's first-level subfolder, a multi root's name); the artifact keeps them per split
      (spodify.encoder.artifact). With several categories the validation and test splits are
      drawn per category (the same fractions of each), with one the split is the single-family one.
    validation_fraction: share of the shapes held out as validation references (choosing
      settings, training previews): in neither the basis nor training
    test_fraction: share held out as test references (the reported tables): in neither the
      basis nor training. Both are drawn from one seeded permutation of the shapes, validation
      first (spodify.pipeline.prepare.split_ids)
    select: which of the remaining (training) shapes fit the basis: all | random | cluster;
      the rest of them are the projected split
    select_n: how many to select for random / cluster; null: min(select_n_max, every training
      candidate), so a preset follows data.num_shapes; a number larger than the candidates fails at
      start-up (`validate_config`)
    select_n_max: the cap of select_n=null: DEFAULT_SELECT_N = 1000 (the paper's n); the embedded
      chairs (conf/data/chairs.yaml) use 4000, where the 128³ oracle keeps chairs whole
      (docs/encoder.md, "More fit rows")
    select_points, select_eigenpairs, select_bandwidth: select=cluster's points per shape P, the
      diffusion map's eigenpairs k, and its kernel bandwidth ε (a number, "knn" or "median");
      the defaults are spodify.selection's (tests/test_cache_keys.py holds them equal)
    """

    name: str = "chairs"
    source: str = "procedural"
    family: str = "chairs"
    families: list[str] = field(default_factory=list)
    roots: list[str] = field(default_factory=list)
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
    select_n_max: int = 1000  # DEFAULT_SELECT_N (defined below; tests/test_config.py holds them equal)
    select_quota: str = "proportional"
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
    store_projected: what the store keeps of the shapes outside the basis (projected training
      rows, validation and test references): alpha (the default) their α = C V only, r float64
      numbers each, encoded after the basis is fitted, so disk grows as n·m + N·r instead of N·m;
      full their whole coefficient row (m float32), as before. In alpha mode the splits are drawn
      over every listed shape (a shape that fails to encode drops out of its split; full mode draws
      them over the encoded ones), and a refit (another fit set) encodes the rows outside the basis
      again unless their full row is in the store (docs/encoder.md, "Storage")
    """

    resolution: int = 128  # docs/encoder.md: the oracle's chairs whole at 128³, k = 8; the paper's 256: encoder=paper
    pad: float = 0.05
    limiter: str = "tanh"
    tanh_scale: float = 8.0  # k; the paper's eq. 2 writes k = 1 (encoder=paper), nearly affine over the cube
    clip_value: float = 0.1
    wavelet: str = "coif1"
    wavelet_mode: str = "symmetric"
    max_rank: int = 1000
    workers: int = 2
    backend: EncoderBackend = EncoderBackend.local  # a misspelt value fails at start-up, naming the choices
    scheduler: Optional[str] = None
    pictures: bool = True
    store_projected: str = "alpha"  # full | alpha (STORE_PROJECTED; a str, not an enum: checkpoints carry the config)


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
    num_classes: int = 0  # > 0: class-conditional (a label embedding added to the noise features); train.py sets it from the data


def small_model() -> ModelConfig:
    """`model=mlp_small` (registered under that name by `spodify.entry.register_configs`) and the guide's
    default network: 0.24M parameters at d = 512."""
    return ModelConfig(width=128, depth=2, emb_dim=64)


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
    model: the guide's network by `_target_` (default: `small_model()`, model=mlp_small);
    train_steps: the guide trains for the first train_steps optimiser steps only, then it and its
      EMA stay as they are and cost nothing (Karras et al. weaken the guide by a shorter training as
      well as a smaller network); null: the whole run.

    The defaults (on, w = 3 for σ ≤ 1, trained for the first 5000 of the run's steps) are the
    measured choice of docs/generator.md.
    """

    enabled: bool = True
    weight: float = 3.0
    sigma_lo: float = 0.0
    sigma_hi: float = 1.0
    model: ModelConfig = field(default_factory=small_model)
    train_steps: Optional[int] = 5000


@dataclass
class ConditioningConfig:
    """One model for several categories (class-conditional EDM, as EDM's `class_labels`).

    enabled: null (auto): conditional when the data has several categories and data.source=multi;
      true: conditional on whatever categories the data has (ShapeNet synsets, ModelNet classes,
      a folder's subfolders); false: unconditional, labels ignored. train.py sets model.num_classes
      (and guide.model.num_classes: the autoguidance guide is class-conditional too) to the number
      of categories; the checkpoint keeps the category names and their training counts;
    label_dropout: the share of training rows whose label is replaced by the null label (index
      num_classes), so the same network also learns the unconditional mixture, which classifier-free
      guidance steers away from (Ho & Salimans 2022); 0: no unconditional mode (CFG then unusable);
    guidance: how generation guides a conditional run: auto (autoguidance with the class-conditional
      guide where the run has one, else cfg) | autoguidance | cfg (the conditional network against
      its own null-label output, at guide.weight unless guidance= says otherwise).
    """

    enabled: Optional[bool] = None
    label_dropout: float = 0.1
    guidance: str = "auto"


@dataclass
class OptimConfig:
    """The optimizer, built by `_target_` as a partial that the module calls with the network's
    parameters (`spodify.training.module.instantiate_parts`): lr, weight_decay, betas, fused are
    its arguments; grad_clip (the global gradient norm, folded into fused AdamW) is the module's."""

    _target_: str = "torch.optim.AdamW"
    _partial_: bool = True
    lr: float = 5e-4
    weight_decay: float = 0.0
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    grad_clip: float = 1.0
    fused: bool = True


@dataclass
class SchedulerConfig:
    """The learning-rate schedule, built by `_target_` as a partial that the module calls with the
    optimizer, trainer.max_steps and the step counter (`spodify.training.schedule.WarmupStableDecay`):
    warmup_steps, a linear warm-up; decay_steps, a linear decay to 0 over the last steps of
    trainer.max_steps; both 0: a constant learning rate."""

    _target_: str = "spodify.training.schedule.WarmupStableDecay"
    _partial_: bool = True
    warmup_steps: int = 0
    decay_steps: int = 0


@dataclass
class EMAConfig:
    """EMA of the weights (used for validation, previews and sampling), for the main network and
    the guide alike.

    gamma: the power-function profile of EDM2 (Karras et al. 2024, "Analyzing and improving the
      training dynamics of diffusion models"): after T steps the EMA is the average of the
      iterates θ_τ weighted ∝ τ^γ — a window that grows with the run (relative width
      σ_rel = √((γ+1)/((γ+2)²(γ+3))), 0.29 at γ = 0, 0.26 at γ = 0.5, 0.19 at γ = 2), so it means the
      same at any max_steps (γ = 0, every iterate weighted alike, β = (t − 1)/t: the 128³ default's measured
      choice since session 20, docs/generator.md "γ = 0: the plain average of every iterate"; 0.5 from
      session 18 to 19; the 64³ experiment and `make demo` keep session 7's γ = 2); null: the exponential profile below;
    decay: β of the exponential profile (gamma null), θ_ema ← β θ_ema + (1 − β) θ;
    warmup: (exponential) decay_t = min(decay, (1 + t)/(10 + t)), so short runs still average sensibly;
    update_every: update every k steps (exponential: with decay^k; power: the exact β over k steps).
    """

    gamma: Optional[float] = 0.0
    decay: float = 0.999
    enabled: bool = True
    warmup: bool = True
    update_every: int = 1


@dataclass
class SamplerConfig:
    """The EDM Heun sampler (`spodify.diffusion.sampling.sample`): num_steps T, the Karras schedule
    σ_min, σ_max, ρ, and Algorithm 2's stochastic churn S_churn, S_min, S_max, S_noise (0: deterministic)."""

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

    max_steps: the paper trains 100k; the default's time on our 2-core CPU is in docs/results.md;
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
    batch_size: rows per optimiser step (per device under DDP; 64: the measured choice of docs/generator.md);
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
    conditioning: ConditioningConfig = field(default_factory=ConditioningConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    scheduler: SchedulerConfig = field(default_factory=SchedulerConfig)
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
    category: Optional[str] = None  # a conditional run: the category to sample (a name or index; null: the mixture in the data's proportions)
    guidance_mode: Optional[str] = None  # a conditional run: autoguidance | cfg (null: the run's conditioning.guidance)
    data: DataConfig = field(default_factory=DataConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)


@dataclass
class EvaluateConfig:
    """evaluate.py (`spodify.pipeline.evaluate`): give run_dir, or samples + references (folders of meshes), or sweep_dir.

    num_samples: generated shapes to score (None: as many as references, the protocol);
    n_points: points per shape; normalization: unit_cube (paper) | unit_sphere;
    max_references: cap on references (None: all);
    emd: also MMD / COV / 1-NNA with the earth mover's distance (off by default: far slower
    than Chamfer per pair, docs/performance.md); emd_method: auction (default; never below
    the exact EMD and at most emd_eps, in length units, above it) | exact (scipy's optimal
    assignment) | sinkhorn (point-cloud-utils, biased low, comparison only); emd_eps: the
    auction's final epsilon (> 0); see spodify.metrics.pairwise_emd;
    split: the references, one of the artifact's reference splits: test (the default, for the
    tables) | validation (for choosing settings); every table and metrics.json say which;
    novelty_train: training rows that shape novelty searches (None: every one, fit and projected
    alike, the paper's protocol; N: the first N, fit rows first — not the protocol, and
    metrics.json's `novelty_train_rows` says so; 0: no novelty);
    baselines: with run_dir, also score the oracle (training shapes decoded through the same
    basis) and a Gaussian fitted to the training α on the same references (spodify.baselines);
    chamfer_threads: CPU threads of the Chamfer engine (None: all CPUs of this process);
    workers: processes that load and sample the source meshes of a run's references and training
    shapes (None: the CPUs of this process; the clouds do not depend on it);
    mesh_format: the file format of the samples evaluate draws into <run>/samples (ply: binary, written
    and read back in ~5 ms a mesh against ~85 ms for obj — 80 s of a 1000-sample evaluation);
    guidance: with run_dir, the autoguidance weight to sample with (None: the run's guide.weight;
    1: the main network alone), guidance_interval: [lo, hi], the σ range where it applies (None:
    the run's guide.sigma_lo/hi); samples drawn at another weight or interval are drawn again;
    guidance_mode: a class-conditional run's autoguidance | cfg (None: the run's conditioning.guidance);
    a class-conditional run is scored per category and for the mixture, with the nearest-reference
    classifier's category_accuracy (spodify.pipeline.evaluate_categories);
    finished Chamfer matrices (and the tiles of an interrupted one) are kept under
    <cache_dir>/chamfer, keyed by the clouds' bytes, so a rerun or a resumed run reuses them.
    """

    run_dir: Optional[str] = None
    samples: Optional[str] = None
    references: Optional[str] = None
    train: Optional[str] = None
    sweep_dir: Optional[str] = None
    out_dir: Optional[str] = None
    num_samples: Optional[int] = None
    max_references: Optional[int] = None
    split: str = "test"
    novelty_train: Optional[int] = None
    baselines: bool = True
    chamfer_threads: Optional[int] = None
    workers: Optional[int] = None
    mesh_format: str = "ply"
    guidance: Optional[float] = None
    guidance_interval: Optional[list[float]] = None
    guidance_mode: Optional[str] = None
    n_points: int = 2048
    normalization: str = "unit_cube"
    seed: int = 0
    emd: bool = False
    emd_method: str = "auction"
    emd_eps: float = 1e-4
    device: str = "auto"
    regenerate: bool = False
    progress: bool = True
    cache_dir: str = ".cache"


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


# The allowed values of the settings that name a choice (checked by spodify.validation).
DATA_SOURCES = ("procedural", "folder", "shapenet", "modelnet", "multi")
SELECT_QUOTAS = ("proportional", "equal", "none")  # data.select_quota: the shared basis's fit rows per category
CONDITIONING_GUIDANCE = ("auto", "autoguidance", "cfg")  # conditioning.guidance / generate.py guidance_mode
SELECT_MODES = ("all", "random", "cluster")
MODELNET_SPLITS = ("train", "test", "all")
BASIS_MODES = ("closed_form", "materialize")
EMBEDDINGS = ("fourier", "positional")
GENERATE_MODES = ("sample", "interpolate", "reconstruct")
TRAIN_ROWS = ("fit", "all")  # SpectralDataModule(train_rows=…): the fit shapes | every shape not held out
FAMILIES = ("chairs", "airplanes", "tables")  # spodify.data.procedural
LIMITERS = ("tanh", "clip", "none")  # spodify.encoder.limiter
STORE_PROJECTED = ("alpha", "full")  # encoder.store_projected: spodify.pipeline.prepare
ALPHA_NORMALIZATIONS = ("minmax", "standard", "global")  # spodify.diffusion.normalize
BASELINES = ("oracle", "gaussian")  # spodify.baselines
BASELINE_GENERATORS = (None, *BASELINES)  # generate.py baseline=…
INTERPOLATE_SPACES = ("latent", "alpha")
MESH_FORMATS = ("obj", "ply", "stl", "off", "glb")
POINTCLOUD_NORMALIZATIONS = ("unit_cube", "unit_sphere")  # evaluate.py normalization=… (spodify.metrics.pointclouds)
EVALUATE_SPLITS = ("test", "validation")  # evaluate.py split=…: the artifact's reference splits
EMD_METHODS = ("auction", "exact", "sinkhorn")  # spodify.metrics.pairwise_emd
MIN_RESOLUTION = 8  # below this the one-level low-pass block is a handful of voxels
DEFAULT_SELECT_N = 1000  # DataConfig.select_n_max's default: data.select_n=null selects min(this, every candidate), the paper's n


__all__ = [
    "as_dict",
    "cfg_value",
    "config_from_record",
    "check_group_overrides",
    "small_model",
    "DataConfig",
    "EncoderConfig",
    "EncoderBackend",
    "PathsConfig",
    "LossConfig",
    "ModelConfig",
    "GuideConfig",
    "ConditioningConfig",
    "OptimConfig",
    "EMAConfig",
    "SamplerConfig",
    "MonitorConfig",
    "TrainerConfig",
    "TrainConfig",
    "GenerateConfig",
    "EvaluateConfig",
    "SchedulerConfig",
    "MISSING",
    "DEFAULT_SELECT_N",
]


def cfg_value(cfg: Any, dotted: str, default: Any = None) -> Any:
    """cfg's value at a dotted key ("data.select"), whether cfg is a DictConfig, a dict or a
    dataclass; `default` where a key on the way is missing or the value is None."""
    node = cfg
    for part in dotted.split("."):
        if node is None:
            return default
        node = node.get(part) if hasattr(node, "get") else getattr(node, part, None)
    return default if node is None else node


_Schema = TypeVar("_Schema")


def config_from_record(schema: type[_Schema], record: Mapping[str, Any] | None) -> _Schema:
    """A schema dataclass (DataConfig, EncoderConfig) from the dict a run or an artifact recorded
    (meta.json's "data" / "encoder"): keys the schema no longer has are dropped, missing ones default."""
    return schema(**{k: v for k, v in (record or {}).items() if k in schema.__dataclass_fields__})


def as_dict(cfg: Any) -> dict:
    """A plain dict of a config node (DictConfig resolved, enums as strings), dict or dataclass."""
    if isinstance(cfg, dict):
        return dict(cfg)
    if OmegaConf.is_config(cfg):
        return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)  # type: ignore[return-value]
    return asdict(cfg)
