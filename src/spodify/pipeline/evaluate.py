"""evaluate.py's body: the paper's metric tables for a run, two mesh folders, or a sweep.

Protocol (the paper's, after PointFlow): every mesh → 2048 area-uniform surface
points (seeded) → normalised per shape to the unit cube → Chamfer-based MMD (× 10³),
COV (%), 1-NNA (%, 50 ideal) and JSD (28³ grid) between generated and reference
shapes; plus shape novelty (each sample's CD to its nearest training shape), mesh
quality of the samples, and the efficiency columns read from the run's own logs.

References for a run are the shapes the model never fitted: the artifact's held-out
(and unselected) shapes, loaded from their sources. Training shapes (for novelty)
are the artifact's fit shapes.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np
import trimesh
import yaml
from tqdm.auto import tqdm

from spodify.data.meshio import MESH_SUFFIXES, MeshError, load_mesh
from spodify.io import atomic_write_json, atomic_write_text

METRIC_COLUMNS = ("mmd_cd", "cov_cd", "nna_cd", "jsd")
QUALITY_COLUMNS = (*METRIC_COLUMNS, "novelty_median", "heldout_novelty_median", "single_component", "watertight", "mean_components", "with_floaters")
HEADERS = {
    "mmd_cd": "MMD-CD ×10³ ↓",
    "cov_cd": "COV-CD % ↑",
    "nna_cd": "1-NNA-CD % (50 ideal)",
    "jsd": "JSD ↓",
    "generator": "generator",
    "novelty_median": "novelty median CD",
    "heldout_novelty_median": "held-out novelty median CD",
    "single_component": "single component %",
    "watertight": "watertight %",
    "mean_components": "components (mean)",
    "with_floaters": "with floaters %",
}


@dataclass
class EvaluateConfig:
    """evaluate.py: give run_dir, or samples + references (folders of meshes), or sweep_dir.

    num_samples: generated shapes to score (None: as many as references, the protocol);
    n_points: points per shape; normalization: unit_cube (paper) | unit_sphere;
    max_references: cap on references (None: all);
    emd: also MMD / COV / 1-NNA with the earth mover's distance (off by default: far slower
    than Chamfer per pair, docs/performance.md); emd_method: auction (default; never below
    the exact EMD and at most emd_eps, in length units, above it) | exact (scipy's optimal
    assignment) | sinkhorn (point-cloud-utils, biased low, comparison only); emd_eps: the
    auction's final epsilon (> 0); see spodify.metrics.pairwise_emd;
    novelty_train: training shapes that shape novelty searches (None: all of them, the paper's
    protocol; N: the first N; 0: no novelty, which saves the largest Chamfer matrix in a sweep);
    baselines: with run_dir, also score the oracle (training shapes decoded through the same
    basis) and a Gaussian fitted to the training α on the same references (spodify.baselines);
    chamfer_threads: CPU threads of the Chamfer engine (None: all CPUs of this process);
    guidance: with run_dir, the autoguidance weight to sample with (None: the run's guide.weight;
    1: the main network alone), guidance_interval: [lo, hi], the σ range where it applies (None:
    the run's guide.sigma_lo/hi); samples drawn at another weight or interval are drawn again;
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
    novelty_train: Optional[int] = None
    baselines: bool = True
    chamfer_threads: Optional[int] = None
    guidance: Optional[float] = None
    guidance_interval: Optional[list[float]] = None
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


def load_mesh_folder(folder: str | Path, limit: int | None = None) -> tuple[list[str], list[trimesh.Trimesh]]:
    """Every mesh file below `folder` (sorted); unreadable ones are reported and skipped."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} is not a directory of meshes")
    paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    if not paths:
        raise FileNotFoundError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) below {folder}")
    names, meshes = [], []
    for p in paths[:limit] if limit else paths:
        try:
            meshes.append(load_mesh(p))
            names.append(str(p.relative_to(folder)))
        except MeshError as exc:
            print(f"[evaluate] skipped {exc}")
    return names, meshes


def pointclouds(meshes: Sequence[trimesh.Trimesh | None], n_points: int, seed: int, normalization: str, desc: str) -> tuple[np.ndarray, list[int]]:
    """(K, P, 3) normalised clouds of the non-empty meshes, and their indices."""
    from spodify.metrics import normalize_unit_cube, normalize_unit_sphere, sample_surface

    keep = [i for i, m in enumerate(meshes) if m is not None and len(m.faces) > 0 and m.area > 0]
    clouds = np.stack([sample_surface(meshes[i], n_points, seed=seed + i) for i in tqdm(keep, desc=desc, unit="mesh")]) if keep else np.zeros((0, n_points, 3), np.float32)
    if normalization == "unit_cube":
        clouds = normalize_unit_cube(clouds) if len(clouds) else clouds
    elif normalization == "unit_sphere":
        clouds = normalize_unit_sphere(clouds) if len(clouds) else clouds
    else:
        raise ValueError(f"unknown normalization {normalization!r}; choose unit_cube or unit_sphere")
    return clouds.astype(np.float32), keep


def evaluate_sets(
    samples: Sequence[trimesh.Trimesh | None],
    references: Sequence[trimesh.Trimesh],
    out_dir: str | Path,
    train: Sequence[trimesh.Trimesh] | None = None,
    cfg: EvaluateConfig | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """All metrics between two mesh sets; writes metrics.{json,csv,md} and plots to out_dir."""
    from spodify.metrics import generation_metrics, mesh_quality, novelty

    cfg = cfg or EvaluateConfig()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = None if cfg.device == "auto" else cfg.device
    t0 = time.perf_counter()
    quality = mesh_quality(list(samples))
    s_pc, s_keep = pointclouds(samples, cfg.n_points, cfg.seed, cfg.normalization, "points: samples")
    r_pc, _ = pointclouds(references, cfg.n_points, cfg.seed + 1_000_003, cfg.normalization, "points: references")
    if len(s_pc) == 0:
        raise ValueError("every generated shape is empty: nothing to evaluate")
    chamfer = dict(threads=cfg.chamfer_threads, resume_dir=Path(cfg.cache_dir) / "chamfer")
    gm = generation_metrics(s_pc, r_pc, device=device, progress=cfg.progress, emd=cfg.emd, emd_method=cfg.emd_method,
                            emd_eps=float(cfg.emd_eps), **chamfer)
    result: dict[str, Any] = {k: gm[k] for k in gm if not isinstance(gm[k], np.ndarray)}
    result.update({k: quality[k] for k in ("single_component", "watertight", "mean_components", "with_floaters", "n_empty")})
    result["num_samples"] = len(samples)
    result["num_references"] = len(references)
    if train is not None and len(train):
        t_pc, _ = pointclouds(train, cfg.n_points, cfg.seed + 2_000_003, cfg.normalization, "points: training")
        nov = novelty(s_pc, t_pc, device=device, progress=cfg.progress, **chamfer)
        d = nov["distances"]
        result.update({"novelty_median": float(np.median(d)), "novelty_mean": float(np.mean(d)), "novelty_min": float(np.min(d))})
        # the same distances for the held-out real shapes: a generator that copies sits left of
        # them, one that breaks shapes far right
        d_ref = novelty(r_pc, t_pc, device=device, progress=cfg.progress, **chamfer)["distances"]
        result["heldout_novelty_median"] = float(np.median(d_ref))
        result["novelty_ratio"] = result["novelty_median"] / result["heldout_novelty_median"] if result["heldout_novelty_median"] > 0 else float("nan")
        _novelty_picture(d, d_ref, out_dir / "novelty.png")
        _novelty_pairs(samples, train, s_keep, nov, out_dir / "novelty_pairs.png")
        atomic_write_json(out_dir / "novelty.json", {"distances": d.tolist(), "nearest_train": nov["indices"].tolist(), "heldout_distances": d_ref.tolist()})
    result["protocol"] = {"n_points": cfg.n_points, "normalization": cfg.normalization, "seed": cfg.seed, "chamfer": "PointFlow (squared NN distances, both ways, summed)"}
    result["seconds"] = time.perf_counter() - t0
    if extra:
        result.update(extra)
    atomic_write_json(out_dir / "metrics.json", result)
    write_table([result], out_dir / "metrics", columns=[c for c in QUALITY_COLUMNS if c in result])
    return result


def _novelty_picture(distances: np.ndarray, heldout_distances: np.ndarray, path: Path) -> None:
    """novelty.png (spodify.viz.novelty); a picture that cannot be drawn is reported, never raised."""
    from spodify.viz.novelty import novelty_histogram

    try:
        novelty_histogram(distances, path, reference_distances=heldout_distances)
    except Exception as exc:  # noqa: BLE001 — the numbers are in metrics.json whatever the picture does
        print(f"[evaluate] no novelty histogram: {type(exc).__name__}: {exc}")


def _novelty_pairs(samples, train, s_keep, nov, path: Path, k: int = 4) -> None:
    """The k most and k least novel samples beside their nearest training shape."""
    from spodify.viz.render import render_pairs

    d = nov["distances"]
    order = np.argsort(d)
    picks = list(order[:k]) + list(order[-k:][::-1]) if len(order) > 2 * k else list(order)
    pairs = [(samples[s_keep[i]], train[int(nov["indices"][i])]) for i in picks]
    titles = [(f"sample {s_keep[i]} (CD {d[i]:.2e})", "nearest training shape") for i in picks]
    try:
        render_pairs(pairs, path, titles=[t for pair in titles for t in pair])
    except RuntimeError as exc:  # no renderer on this machine: the numbers still stand
        print(f"[evaluate] no novelty picture: {exc}")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else (f"{v:.4g}" if abs(v) < 1000 else f"{v:.0f}")
    return str(v)


def write_table(rows: list[dict], stem: Path, columns: Sequence[str], keys: Sequence[str] = ()) -> str:
    """rows → <stem>.md and <stem>.csv (columns: keys first, then metrics); returns the Markdown."""
    cols = list(keys) + [c for c in columns]
    md = io.StringIO()
    md.write("| " + " | ".join(HEADERS.get(c, c) for c in cols) + " |\n")
    md.write("|" + "---|" * len(cols) + "\n")
    for r in rows:
        md.write("| " + " | ".join(_fmt(r.get(c, "")) for c in cols) + " |\n")
    text = md.getvalue()
    atomic_write_text(stem.with_suffix(".md"), text)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({c: r.get(c, "") for c in cols})
    atomic_write_text(stem.with_suffix(".csv"), buf.getvalue())
    return text


def efficiency_row(run_dir: Path, artifact_meta: dict, d: int) -> dict[str, Any]:
    """The paper's Table 4 columns from the run's own run.json and samples/generation.json."""
    run = json.loads((run_dir / "run.json").read_text()) if (run_dir / "run.json").exists() else {}
    gen_path = run_dir / "samples" / "generation.json"
    gen = json.loads(gen_path.read_text()) if gen_path.exists() else {}
    R = int(artifact_meta.get("resolution", 0))
    return {
        "representation_dim": d,
        "compression_rate": d / R**3 if R else float("nan"),
        "train_peak_memory_mb": max((v for v in run.get("peak_memory", {}).values() if isinstance(v, (int, float))), default=None),
        "it_per_s": run.get("it_per_s"),
        "train_duration_s": run.get("wall_time_s"),
        "inference_s_per_object": gen.get("seconds_per_object"),
        "sampling_s_per_object": gen.get("sampling_seconds_per_object"),
        "decoding_s_per_object": gen.get("decoding_seconds_per_object"),
    }


def run_overrides(run_dir: Path) -> dict[str, str]:
    """Hydra's overrides of a run (key → value string), from .hydra/overrides.yaml."""
    p = run_dir / ".hydra" / "overrides.yaml"
    if not p.exists():
        return {}
    out = {}
    for item in yaml.safe_load(p.read_text()) or []:
        if "=" in item and not item.startswith("hydra."):
            k, v = item.split("=", 1)
            out[k.lstrip("+~")] = v
    return out


def evaluate_folders(cfg: EvaluateConfig) -> dict[str, Any]:
    """samples=<dir> references=<dir> [train=<dir>]: the same metrics for any two mesh sets."""
    _, samples = load_mesh_folder(cfg.samples, cfg.num_samples)
    _, refs = load_mesh_folder(cfg.references, cfg.max_references)
    train = load_mesh_folder(cfg.train)[1] if cfg.train else None
    out = Path(cfg.out_dir or Path(cfg.samples).parent / "eval")
    result = evaluate_sets(samples, refs, out, train, cfg, {"samples": str(cfg.samples), "references": str(cfg.references)})
    _print(out)
    return result


def _print(out: Path) -> None:
    print((out / "metrics.md").read_text())
    print(f"[evaluate] wrote {out}/metrics.json, metrics.csv, metrics.md")


def _sort_value(v: Any) -> tuple:
    """Override values in their natural order: numbers by value, before any text."""
    try:
        return (0, float(v), "")
    except (TypeError, ValueError):
        return (1, 0.0, "" if v is None else str(v))


def evaluate_sweep(cfg: EvaluateConfig, evaluate_run) -> list[dict]:
    """sweep_dir=<hydra multirun dir>: one row per run with its overrides as columns."""
    sweep = Path(cfg.sweep_dir)
    runs = sorted(p.parent for p in sweep.rglob("run.json"))
    if not runs:
        raise FileNotFoundError(f"no finished runs (run.json) below {sweep}")
    rows, keys = [], []
    for run in runs:
        m = run / "eval" / "metrics.json"
        metrics = json.loads(m.read_text()) if m.exists() and not cfg.regenerate else evaluate_run(EvaluateConfig(**{**cfg.__dict__, "run_dir": str(run), "sweep_dir": None, "out_dir": None}))
        ov = run_overrides(run)
        keys += [k for k in ov if k not in keys]
        rows.append({**ov, **metrics, "run": run.name})
    rows.sort(key=lambda r: tuple(_sort_value(r.get(k)) for k in keys))  # d = 256, 512, 786, 1000, not by name
    cols = [c for c in (*METRIC_COLUMNS, "novelty_median", "single_component", "watertight", "it_per_s", "inference_s_per_object") if any(c in r for r in rows)]
    text = write_table(rows, sweep / "sweep_metrics", cols, keys=keys)
    atomic_write_json(sweep / "sweep_metrics.json", rows)
    print(text)
    print(f"[evaluate] wrote {sweep}/sweep_metrics.md, .csv, .json")
    return rows


def _source_meshes(artifact_meta: dict, ids: Sequence[str], desc: str) -> list[trimesh.Trimesh]:
    """The source meshes of artifact shape ids (procedural or files), in the given order."""
    from spodify.config import DataConfig
    from spodify.data.sources import list_sources

    data = DataConfig(**{k: v for k, v in artifact_meta["data"].items() if k in DataConfig.__dataclass_fields__})
    by_id = {s.id: s for s in list_sources(data)}
    out = []
    for i in tqdm(ids, desc=desc, unit="mesh"):
        try:
            out.append(by_id[i].load())
        except (KeyError, MeshError) as exc:
            print(f"[evaluate] reference {i} unavailable: {exc}")
    return out


def evaluate_run(cfg: EvaluateConfig) -> dict[str, Any]:
    """run_dir=<training run>: sample (or reuse samples), score against shapes the model never fitted."""
    from spodify.pipeline.generate import find_checkpoint, generate_samples, load_model

    run_dir = Path(cfg.run_dir)
    generator, artifact = load_model(find_checkpoint(run_dir), cfg.device)
    generator.set_guidance(getattr(cfg, "guidance", None), getattr(cfg, "guidance_interval", None))
    held_out = artifact.reference_ids  # never the unselected (projected) shapes: a model may train on those
    ref_ids = held_out[: cfg.max_references] if cfg.max_references else held_out
    if not ref_ids:
        raise ValueError(f"the artifact {artifact.root} has no held-out shapes: train with data.heldout_fraction > 0 to evaluate")
    n = cfg.num_samples or len(ref_ids)
    sample_dir = run_dir / "samples"
    gen_path = sample_dir / "generation.json"
    gen = json.loads(gen_path.read_text()) if gen_path.exists() else {}
    if cfg.regenerate or gen.get("num_samples", 0) < n or "meshes" not in gen or float(gen.get("guidance", 1.0)) != generator.guidance \
            or tuple(float(v) for v in gen.get("guidance_interval", (0.0, "inf"))) != generator.guidance_interval:  # JSON keeps inf as "inf"
        gen = generate_samples(generator, artifact, sample_dir, num_samples=n, seed=cfg.seed, sampler=dict(generator.sampler), progress=cfg.progress)
    files = gen["meshes"][:n]
    samples = [trimesh.load(sample_dir / f, force="mesh", process=False) if f else None for f in files]
    refs = _source_meshes(artifact.meta, ref_ids, "references")
    train_alpha, train_ids = artifact.training_rows(generator.d, include_projected=generator.trains_on_projected)
    n_train = len(train_ids) if cfg.novelty_train is None else int(cfg.novelty_train)
    train = _source_meshes(artifact.meta, train_ids[:n_train], "training shapes") if n_train > 0 else None
    extra = {"run_dir": str(run_dir), "d": generator.d, "guidance": generator.guidance, "guidance_interval": list(generator.guidance_interval), "artifact": str(artifact.root), **efficiency_row(run_dir, artifact.meta, generator.d)}
    out = Path(cfg.out_dir or run_dir / "eval")
    result = evaluate_sets(samples, refs, out, train, cfg, {"generator": "model", **extra})
    if cfg.baselines:
        result["baselines"] = evaluate_baselines(artifact, train_alpha, refs, train, len(samples), out, cfg)
        rows = [result, *result["baselines"].values()]
        write_table(rows, out / "metrics", columns=[c for c in QUALITY_COLUMNS if c in result], keys=["generator"])
        atomic_write_json(out / "metrics.json", result)
    eff = {k: extra[k] for k in ("representation_dim", "compression_rate", "train_peak_memory_mb", "it_per_s", "train_duration_s", "inference_s_per_object")}
    write_table([eff], out / "efficiency", columns=list(eff))
    _print(out)
    print((out / "efficiency.md").read_text())
    return result


def evaluate_baselines(artifact, train_alpha: np.ndarray, refs, train, n: int, out: Path, cfg: EvaluateConfig) -> dict[str, dict]:
    """The oracle and the Gaussian-α baseline (spodify.baselines), n shapes each, decoded through the
    run's basis and scored against the same references; each writes <out>/baselines/<name>/."""
    from spodify.baselines import BASELINES, baseline_alpha
    from spodify.encoder.decode import decode_features

    rows = {}
    for kind in BASELINES:
        # the runs of a λ sweep share artifact, d and references: score each baseline once per process
        key = baseline_key(kind, artifact.content_hash, train_alpha, n, refs, train, cfg)
        if key not in _BASELINE_ROWS:
            alpha = baseline_alpha(kind, train_alpha, n, seed=cfg.seed)
            meshes = decode_features(alpha, artifact, progress=cfg.progress)
            r = evaluate_sets(meshes, refs, out / "baselines" / kind, train, cfg, {"generator": kind, "d": int(train_alpha.shape[1])})
            _BASELINE_ROWS[key] = {k: v for k, v in r.items() if k != "protocol"}
        else:
            atomic_write_json(out / "baselines" / kind / "metrics.json", _BASELINE_ROWS[key])
        rows[kind] = _BASELINE_ROWS[key]
    return rows


_BASELINE_ROWS: dict[tuple, dict] = {}
# The EvaluateConfig fields a baseline's scores depend on (in `baseline_key`), and the rest with why not
# (tests/test_cache_keys.py fails on a field in neither).
BASELINE_KEY_FIELDS = ("seed", "n_points", "normalization", "emd", "emd_method", "emd_eps", "max_references", "novelty_train",
                       "num_samples")
BASELINE_KEY_IGNORES = {
    "run_dir": "the run's artifact (content hash), training α and references are in the key",
    "samples": "folders mode: no baselines", "references": "folders mode: no baselines", "train": "folders mode: no baselines",
    "sweep_dir": "each run's artifact, α and references are in the key", "out_dir": "where the rows are written, not what they hold",
    "baselines": "whether baselines run at all", "chamfer_threads": "the same distances on more threads",
    "guidance": "the trained model's sampling, not a baseline's", "guidance_interval": "the trained model's sampling, not a baseline's",
    "device": "the same numbers on another device", "regenerate": "the trained model's samples, not a baseline's",
    "progress": "progress bars", "cache_dir": "where Chamfer matrices are cached (keyed by the clouds' bytes)",
}


def baseline_key(kind: str, artifact_hash: str, train_alpha: np.ndarray, n: int, refs, train, cfg: EvaluateConfig) -> tuple:
    """What a baseline's scores depend on: its kind, the artifact, the training α (their bytes), n, the
    references and training shapes (count and content digest where they are arrays) and `BASELINE_KEY_FIELDS`."""
    import hashlib

    def digest(x) -> str:
        if x is None:
            return "none"
        if isinstance(x, np.ndarray):
            return hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest()[:16] + str(x.shape)
        return f"{type(x).__name__}:{len(x)}"

    return (kind, artifact_hash, digest(np.asarray(train_alpha)), int(n), digest(refs), digest(train),
            tuple(repr(getattr(cfg, f)) for f in BASELINE_KEY_FIELDS))


def evaluate(cfg: EvaluateConfig) -> Any:
    """Dispatch on which of run_dir / samples+references / sweep_dir is given."""
    from spodify.config import validate_config

    validate_config(cfg, "evaluate")
    if cfg.sweep_dir:
        return evaluate_sweep(cfg, evaluate_run)
    if cfg.run_dir:
        return evaluate_run(cfg)
    if cfg.samples and cfg.references:
        return evaluate_folders(cfg)
    raise ValueError("evaluate.py needs run_dir=<training run>, or samples=<dir> references=<dir>, or sweep_dir=<multirun dir>")
