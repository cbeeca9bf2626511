"""evaluate.py's body: the paper's metric tables for a run, two mesh folders, or a sweep.

Protocol (the paper's, after PointFlow): every mesh → 2048 area-uniform surface
points (seeded) → normalised per shape to the unit cube → Chamfer-based MMD (× 10³),
COV (%), 1-NNA (%, 50 ideal) and JSD (28³ grid) between generated and reference
shapes; plus shape novelty (each sample's CD to its nearest training shape), mesh
quality of the samples, and the efficiency columns read from the run's own logs.

References for a run are one of the artifact's reference splits, loaded from their
sources: `split=test` (the default: the shapes the tables report) or `split=validation`
(the shapes settings are chosen on); neither is in the basis or in training. Novelty
searches every training row of the run (fit, and projected with train_rows=all) by
default, and reads the samples' distances against two reference points: the oracle's
(training shapes decoded: what copies score) and the references' own (new shapes from
the same distribution); `spodify.metrics.novelty_verdict` puts that in one sentence.

Beside metrics.{json,csv,md} and the PNGs, evaluate_run and evaluate_folders write report.html
(`spodify.viz.report`): the table with the baseline rows, the galleries, the novelty pictures,
the run's settings and timings, in one file that opens from disk.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
import trimesh
import yaml
from tqdm.auto import tqdm

from spodify.baselines import BASELINES, baseline_alpha
from spodify.config import POINTCLOUD_NORMALIZATIONS, DataConfig, EvaluateConfig, config_from_record
from spodify.data.meshio import MESH_SUFFIXES, MeshError, load_mesh
from spodify.data.sources import list_sources
from spodify.io import atomic_save_npy, atomic_write_bytes, atomic_write_json, atomic_write_text
from spodify.metrics import (
    generation_metrics,
    has_surface,
    mesh_pointcloud,
    mesh_quality_row,
    novelty,
    novelty_verdict,
    quality_summary,
    usable_pointclouds,
)
from spodify.pipeline.generate import find_checkpoint, generate_samples, load_model, samples_key
from spodify.pipeline.mesh_sets import decoded_meshes, mesh_files
from spodify.timing import Stopwatch
from spodify.validation import validate_config

METRIC_COLUMNS = ("mmd_cd", "cov_cd", "nna_cd", "jsd")
QUALITY_COLUMNS = (*METRIC_COLUMNS, "novelty_median", "novelty_ratio", "single_component", "watertight", "mean_components", "with_floaters")
HEADERS = {
    "mmd_cd": "MMD-CD ×10³ ↓",
    "cov_cd": "COV-CD % ↑",
    "nna_cd": "1-NNA-CD % (50 ideal)",
    "jsd": "JSD ↓",
    "generator": "generator",
    "novelty_median": "novelty median CD",
    "novelty_ratio": "novelty ÷ references'",
    "heldout_novelty_median": "references' novelty median CD",
    "single_component": "single component %",
    "watertight": "watertight %",
    "mean_components": "components (mean)",
    "with_floaters": "with floaters %",
}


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


def pointclouds(meshes: Sequence[trimesh.Trimesh | None], n_points: int, seed: int, normalization: str, desc: str,
                first_index: int = 0) -> tuple[np.ndarray, list[int]]:
    """(K, P, 3) normalised clouds of the non-empty meshes, and their indices: the protocol's one
    definition (`spodify.metrics.usable_pointclouds`), with the progress bar of this evaluation."""
    if normalization not in POINTCLOUD_NORMALIZATIONS:
        raise ValueError(f"unknown normalization {normalization!r}; choose unit_cube or unit_sphere")
    return usable_pointclouds(meshes, n_points, seed, normalization, first_index=first_index, progress=bool(desc), desc=desc)


def quality_and_clouds(meshes: Sequence[trimesh.Trimesh | None], cfg: EvaluateConfig, seed: int, desc: str
                       ) -> tuple[dict[str, Any], np.ndarray, list[int]]:
    """One read of each mesh of a set (a list or a `LazyMeshes`): `mesh_quality`'s summary, and the
    clouds (K, P, 3) and indices of the meshes with a surface, as `pointclouds` gives them (mesh i
    sampled as index i). A lazy set holds one chunk at a time, so a 256³ set never sits in memory whole."""
    if cfg.normalization not in POINTCLOUD_NORMALIZATIONS:
        raise ValueError(f"unknown normalization {cfg.normalization!r}; choose unit_cube or unit_sphere")
    if len(meshes) == 0:
        raise ValueError("mesh_quality needs at least one mesh")
    rows, clouds, keep = [], [], []
    for i, mesh in enumerate(tqdm(meshes, desc=desc, unit="mesh", disable=not cfg.progress)):
        rows.append(mesh_quality_row(mesh))
        if has_surface(mesh):
            clouds.append(mesh_pointcloud(mesh, cfg.n_points, seed, i, cfg.normalization))
            keep.append(i)
    pc = np.stack(clouds) if clouds else np.zeros((0, cfg.n_points, 3), np.float32)
    return quality_summary(rows), pc, keep


def evaluate_sets(
    samples: Sequence[trimesh.Trimesh | None],
    references: Sequence[trimesh.Trimesh] | None,
    out_dir: str | Path,
    train: Sequence[trimesh.Trimesh] | None = None,
    cfg: EvaluateConfig | None = None,
    extra: dict[str, Any] | None = None,
    *,
    ref_pc: np.ndarray | None = None,
    train_pc: np.ndarray | None = None,
    train_mesh: Callable[[int], trimesh.Trimesh] | None = None,
    timer: Stopwatch | None = None,
) -> dict[str, Any]:
    """All metrics between two mesh sets; writes metrics.{json,csv,md} and plots to out_dir.

    samples: a list, or a `spodify.pipeline.mesh_sets.LazyMeshes` (files, decoded rows) read once for
    quality and clouds, so that a set of 256³ meshes is never in memory whole.
    ref_pc / train_pc: the references' / training shapes' clouds (K, P, 3) when already
    sampled (then `references` / `train` may be None); train_mesh(i): the i-th training mesh,
    for the novelty picture (default: train[i]). Stage times go to `timer` and to
    metrics.json's `stage_seconds`.
    """
    cfg = cfg or EvaluateConfig()
    timer = timer or Stopwatch()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = None if cfg.device == "auto" else cfg.device
    t0 = time.perf_counter()
    with timer.step("point clouds"):
        label = (extra or {}).get("generator", "samples")
        quality, s_pc, s_keep = quality_and_clouds(samples, cfg, cfg.seed, f"quality + points: {label}")
        if ref_pc is None:
            ref_pc, _ = pointclouds(references or [], cfg.n_points, cfg.seed + 1_000_003, cfg.normalization, "points: references")
        if train_pc is None and train is not None and len(train):
            train_pc, _ = pointclouds(train, cfg.n_points, cfg.seed + 2_000_003, cfg.normalization, "points: training")
    if len(s_pc) == 0:
        raise ValueError("every generated shape is empty: nothing to evaluate")
    chamfer = dict(threads=cfg.chamfer_threads, resume_dir=Path(cfg.cache_dir) / "chamfer")
    with timer.step("metrics"):
        gm = generation_metrics(s_pc, ref_pc, device=device, progress=cfg.progress, emd=cfg.emd, emd_method=cfg.emd_method,
                                emd_eps=float(cfg.emd_eps), **chamfer)
    result: dict[str, Any] = {k: gm[k] for k in gm if not isinstance(gm[k], np.ndarray)}
    result.update({k: quality[k] for k in ("single_component", "watertight", "mean_components", "with_floaters", "n_empty")})
    result["num_samples"] = len(samples)
    result["num_references"] = int(len(ref_pc))
    result["novelty_train_rows"] = 0 if train_pc is None else int(len(train_pc))
    if train_pc is not None and len(train_pc):
        with timer.step("novelty"):
            nov = novelty(s_pc, train_pc, device=device, progress=cfg.progress, **chamfer)
            d = nov["distances"]
            result.update({"novelty_median": float(np.median(d)), "novelty_mean": float(np.mean(d)), "novelty_min": float(np.min(d))})
            # the same distances for the references: a generator that copies sits left of them,
            # one that breaks shapes far right (cached by content: searched once per reference set)
            d_ref = novelty(ref_pc, train_pc, device=device, progress=cfg.progress, **chamfer)["distances"]
            result["heldout_novelty_median"] = float(np.median(d_ref))
            result["novelty_ratio"] = result["novelty_median"] / result["heldout_novelty_median"] if result["heldout_novelty_median"] > 0 else float("nan")
        with timer.step("pictures"):
            _novelty_picture(d, d_ref, out_dir / "novelty.png")
            _novelty_pairs(samples, train_mesh or (lambda i: train[i]), s_keep, nov, out_dir / "novelty_pairs.png")
        atomic_write_json(out_dir / "novelty.json", {"distances": d.tolist(), "nearest_train": nov["indices"].tolist(), "heldout_distances": d_ref.tolist()})
    result["protocol"] = {"n_points": cfg.n_points, "normalization": cfg.normalization, "seed": cfg.seed, "chamfer": "PointFlow (squared NN distances, both ways, summed)"}
    result["seconds"] = time.perf_counter() - t0
    if extra:
        result.update(extra)
    result["stage_seconds"] = dict(timer.seconds)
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


def _novelty_pairs(samples, train_mesh, s_keep, nov, path: Path, k: int = 4) -> None:
    """The k most and k least novel samples beside their nearest training shape (train_mesh(i): the i-th)."""
    from spodify.viz.render import render_pairs

    d = nov["distances"]
    order = np.argsort(d)
    picks = list(order[:k]) + list(order[-k:][::-1]) if len(order) > 2 * k else list(order)
    pairs = [(samples[s_keep[i]], train_mesh(int(nov["indices"][i]))) for i in picks]
    titles = [(f"sample {s_keep[i]} (CD {d[i]:.2e})", "nearest training shape") for i in picks]
    try:
        render_pairs(pairs, path, titles=[t for pair in titles for t in pair])
    except RuntimeError as exc:  # no renderer on this machine: the numbers still stand
        print(f"[evaluate] no novelty picture: {exc}")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else (f"{v:.4g}" if abs(v) < 1000 else f"{v:.0f}")
    return str(v)


def write_table(rows: list[dict], stem: Path, columns: Sequence[str], keys: Sequence[str] = (), caption: str = "") -> str:
    """rows → <stem>.md and <stem>.csv (columns: keys first, then metrics); returns the Markdown.
    caption: lines printed under the Markdown table (the CSV holds the rows only)."""
    cols = list(keys) + [c for c in columns]
    md = io.StringIO()
    md.write("| " + " | ".join(HEADERS.get(c, c) for c in cols) + " |\n")
    md.write("|" + "---|" * len(cols) + "\n")
    for r in rows:
        md.write("| " + " | ".join(_fmt(r.get(c, "")) for c in cols) + " |\n")
    if caption:
        md.write("\n" + caption.rstrip() + "\n")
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
    timer = Stopwatch()
    result = evaluate_sets(samples, refs, out, train, cfg, {"samples": str(cfg.samples), "references": str(cfg.references)}, timer=timer)
    if train and "novelty_median" in result:

        with timer.step("novelty"):  # no basis, no oracle: the training meshes sampled afresh are the copies
            t_pc, _ = pointclouds(train, cfg.n_points, cfg.seed + 2_000_003, cfg.normalization, "points: training")
            c_pc, _ = pointclouds(train[: len(samples)], cfg.n_points, cfg.seed + 3_000_003, cfg.normalization, "points: copies")
            d_copy = novelty(c_pc, t_pc, progress=cfg.progress, threads=cfg.chamfer_threads, resume_dir=Path(cfg.cache_dir) / "chamfer")
        result["copies_novelty_median"] = float(np.median(d_copy["distances"]))
        result["novelty_verdict"] = novelty_verdict(result["novelty_median"], result["heldout_novelty_median"],
                                                    result["copies_novelty_median"])
        result["stage_seconds"] = dict(timer.seconds)
        atomic_write_json(out / "metrics.json", result)
        write_table([result], out / "metrics", columns=[c for c in QUALITY_COLUMNS if c in result],
                    caption=f"Verdict: {result['novelty_verdict']['sentence']}")
    gallery = _render_gallery(samples, out / "gallery.png", "sample")
    write_report(out, result, {"samples: gallery": gallery})
    _print(out)
    return result


_ABSENT = object()
KEY_SETTINGS = ("data.name", "data.num_shapes", "data.validation_fraction", "data.test_fraction", "data.select", "data.select_n", "data.select_n_max",
                "encoder.resolution", "encoder.tanh_scale", "encoder.limiter", "d", "train_rows", "batch_size", "trainer.max_steps", "model.width", "model.depth",
                "guide.enabled", "guide.weight", "ema.gamma", "loss.lambda", "sampler.num_steps", "seed")


def run_settings(run_dir: Path) -> tuple[dict[str, Any], Optional[str]]:
    """A run's key settings (dotted key → value, from .hydra/config.yaml, plus its command-line
    overrides) and the composed config's YAML text; empty where the run has no .hydra folder."""
    path = run_dir / ".hydra" / "config.yaml"
    text = path.read_text() if path.is_file() else None
    cfg = (yaml.safe_load(text) or {}) if text else {}
    settings: dict[str, Any] = {}
    for key in KEY_SETTINGS:
        node: Any = cfg
        for part in key.split("."):
            node = node.get(part, _ABSENT) if isinstance(node, dict) else _ABSENT
        if node is not _ABSENT:
            settings[key] = "null" if node is None else node
    overrides = run_overrides(run_dir)
    if overrides:
        settings["command-line overrides"] = " ".join(f"{k}={v}" for k, v in overrides.items())
    return settings, text


def write_report(out: Path, result: dict[str, Any], galleries: dict[str, Optional[Path]], run_dir: Optional[Path] = None) -> Optional[Path]:
    """<out>/report.html (spodify.viz.report), written atomically; a report that cannot be built
    is reported, never raised (metrics.json and the tables are written by then)."""
    from spodify.viz.report import report_html

    try:
        settings, config_text = run_settings(run_dir) if run_dir is not None else ({}, None)
        for k in ("guidance", "guidance_interval", "artifact"):
            if result.get(k) is not None:
                settings[k] = result[k]
        images = {**galleries, "novelty: distance to the nearest training shape": out / "novelty.png",
                  "novelty: the most and least novel samples beside their nearest training shape": out / "novelty_pairs.png"}
        columns = [c for c in QUALITY_COLUMNS if c in result]
        title = f"SpoDify evaluation: {run_dir.name}" if run_dir is not None else "SpoDify evaluation"
        text = report_html(result, images, columns, HEADERS, settings, config_text, title=title)
        return atomic_write_text(out / "report.html", text)
    except Exception as exc:  # noqa: BLE001 — the numbers are in metrics.json whatever the page does
        print(f"[evaluate] no report.html: {type(exc).__name__}: {exc}")
        return None


def _render_gallery(meshes: Sequence[trimesh.Trimesh | None], path: Path, label: str, n: int = 16) -> Optional[Path]:
    """The first n meshes in a 4-column grid (spodify.viz.render), as generate.py draws samples; None
    where this machine cannot render (the numbers still stand)."""
    from spodify.viz.render import render_meshes

    shown = list(meshes[:n])
    if not shown:
        return None
    try:
        render_meshes(shown, path, ncols=4, titles=[f"{label} {i}" for i in range(len(shown))])
        return path
    except Exception as exc:  # noqa: BLE001 — a missing renderer must not lose the metrics
        print(f"[evaluate] no {label} gallery: {type(exc).__name__}: {exc}")
        return None


def _print(out: Path) -> None:
    print((out / "metrics.md").read_text())
    print(f"[evaluate] wrote {out}/metrics.json, metrics.csv, metrics.md")
    if (out / "report.html").is_file():
        print(f"[evaluate] open {(out / 'report.html').resolve()} in a browser: the tables, galleries and settings in one page")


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


def _source_meshes(artifact_meta: dict, ids: Sequence[str], desc: str, progress: bool = True) -> list[trimesh.Trimesh | None]:
    """The source meshes of artifact shape ids (procedural or files), in the given order; None
    (reported) where a source is gone or unreadable."""
    data = config_from_record(DataConfig, artifact_meta["data"])
    by_id = {s.id: s for s in list_sources(data)}
    out: list[trimesh.Trimesh | None] = []
    for i in tqdm(ids, desc=desc, unit="mesh", disable=not progress):
        try:
            out.append(by_id[i].load())
        except (KeyError, MeshError) as exc:
            print(f"[evaluate] {desc}: shape {i} unavailable: {exc}")
            out.append(None)
    return out


POINTCLOUD_CACHE_VERSION = 2  # bump when pointclouds() could give other clouds for the same inputs (2: metrics.mesh_pointcloud)


def _row_keys(artifact) -> dict[str, str]:
    """Shape id → its store key (encoder settings + source content) for every split of the artifact."""
    keys: dict[str, str] = {}
    for split, lst in (artifact.meta.get("row_keys") or {}).items():
        ids = artifact.split_ids(split) if split in ("fit", "projected", "validation", "test") else []
        keys.update(zip(ids, lst))
    return keys


def artifact_clouds(artifact, ids: Sequence[str], cfg: EvaluateConfig, seed: int, desc: str) -> tuple[np.ndarray, list[int]]:
    """Clouds (K, P, 3) of the source meshes of artifact shape ids, sampled as `pointclouds` does
    (mesh i with index i), and the indices into `ids` that have one; cached by content.

    The cache file (<cache_dir>/pointclouds/<key>.npy, its ids beside it in <key>.json, written
    last) is keyed by every shape's store key (encoder settings + source content; the artifact's
    content hash and the id for an artifact without row keys), n_points, seed and normalization,
    so a second evaluation of the same artifact reuses it and a changed shape never does.
    """
    keys = _row_keys(artifact)
    record = {"v": POINTCLOUD_CACHE_VERSION, "n_points": int(cfg.n_points), "seed": int(seed), "normalization": cfg.normalization,
              "shapes": [keys.get(i) or f"{artifact.content_hash}:{i}" for i in ids]}
    digest = hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:24]
    root = Path(cfg.cache_dir) / "pointclouds"
    npy, index = root / f"{digest}.npy", root / f"{digest}.json"
    if index.exists() and npy.exists():
        kept = json.loads(index.read_text())["kept"]
        clouds = np.load(npy)
        if clouds.shape == (len(kept), cfg.n_points, 3):
            return clouds, list(kept)
    clouds, kept = _source_clouds(artifact.meta, list(ids), cfg, seed, desc)
    atomic_save_npy(npy, clouds)
    atomic_write_json(index, {"kept": list(kept), "num_ids": len(ids)})  # last: the pair is complete
    return clouds, list(kept)


CLOUD_CHUNK = 64  # source meshes per worker task


def _cloud_chunk(meta: dict, ids: list[str], start: int, n_points: int, seed: int, normalization: str) -> tuple[np.ndarray, list[int]]:
    """Worker: clouds of the source meshes ids (the j-th sampled as index start + j) and their
    indices start + j; shapes that cannot be loaded are left out (and reported)."""
    with contextlib.redirect_stderr(io.StringIO()):  # one bar for the whole set, not one per chunk
        meshes = _source_meshes(meta, ids, "source meshes", progress=False)
        clouds, keep = pointclouds(meshes, n_points, seed, normalization, "", first_index=start)
    return clouds, [start + k for k in keep]


def _source_clouds(meta: dict, ids: list[str], cfg: EvaluateConfig, seed: int, desc: str) -> tuple[np.ndarray, list[int]]:
    """Clouds of the source meshes of ids, loaded and sampled in cfg.workers processes (chunks of
    CLOUD_CHUNK); the same clouds as `pointclouds(_source_meshes(...), ..., seed, ...)` whatever the
    worker count (mesh i is sampled as index i)."""
    workers = int(cfg.workers or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))
    chunks = [(ids[a : a + CLOUD_CHUNK], a) for a in range(0, len(ids), CLOUD_CHUNK)]
    parts: list[tuple[np.ndarray, list[int]]] = []
    with tqdm(total=len(ids), desc=f"points: {desc}", unit="mesh", disable=not cfg.progress) as bar:
        if workers <= 1 or len(chunks) <= 1:
            for chunk, a in chunks:
                parts.append(_cloud_chunk(meta, chunk, a, cfg.n_points, seed, cfg.normalization))
                bar.update(len(chunk))
        else:
            with ProcessPoolExecutor(max_workers=min(workers, len(chunks)), mp_context=get_context("fork")) as pool:
                futures = [pool.submit(_cloud_chunk, meta, chunk, a, cfg.n_points, seed, cfg.normalization) for chunk, a in chunks]
                for (chunk, _), fut in zip(chunks, futures):
                    parts.append(fut.result())
                    bar.update(len(chunk))
    kept = [k for _, keep in parts for k in keep]
    clouds = np.concatenate([c for c, _ in parts if len(c)]) if kept else np.zeros((0, cfg.n_points, 3), np.float32)
    return clouds.astype(np.float32), kept


SAMPLE_BATCH = 64  # rows per sampler call when evaluate draws a run's samples (part of their samples_key)


def _samples_for(generator, artifact, sample_dir: Path, n: int, cfg: EvaluateConfig) -> dict:
    """generation.json of the run's samples, drawn again unless what made them (`samples_key`:
    weights, count, seed, sampler settings, guidance) is what this evaluation asks for."""
    gen_path = sample_dir / "generation.json"
    gen = json.loads(gen_path.read_text()) if gen_path.exists() else {}
    key = samples_key(generator, n, SAMPLE_BATCH, cfg.seed, dict(generator.sampler))
    if cfg.regenerate or gen.get("samples_key") != key or "meshes" not in gen:
        if gen:
            print(f"[evaluate] {sample_dir}: its samples were made otherwise (samples_key {gen.get('samples_key')} != {key}): sampling again")
        gen = generate_samples(generator, artifact, sample_dir, num_samples=n, batch_size=SAMPLE_BATCH, seed=cfg.seed,
                               sampler=dict(generator.sampler), mesh_format=cfg.mesh_format, progress=cfg.progress)
    return gen


def evaluate_run(cfg: EvaluateConfig) -> dict[str, Any]:
    """run_dir=<training run>: sample (or reuse samples made the same way), score against one
    reference split (cfg.split), with the oracle and Gaussian rows and novelty against every
    training row; writes <run>/eval/metrics.{json,md,csv}, efficiency.*, pictures."""
    timer = Stopwatch()
    run_dir = Path(cfg.run_dir)
    with timer.step("load"):
        generator, artifact = load_model(find_checkpoint(run_dir), cfg.device)
        generator.set_guidance(getattr(cfg, "guidance", None), getattr(cfg, "guidance_interval", None), getattr(cfg, "guidance_mode", None))
    if generator.num_classes:  # a class-conditional run: the tables per category and for the mixture (issue 28)
        from spodify.pipeline.evaluate_categories import evaluate_run_per_category

        return evaluate_run_per_category(cfg, generator, artifact, run_dir, timer)
    split_ids = artifact.split_ids(cfg.split)  # never a fit or projected row: a model trains on those
    ref_ids = split_ids[: cfg.max_references] if cfg.max_references else split_ids
    if not ref_ids:
        raise ValueError(f"the artifact {artifact.root} has no {cfg.split} shapes: build it with data.{cfg.split}_fraction > 0 to evaluate")
    n = cfg.num_samples or len(ref_ids)
    sample_dir = run_dir / "samples"
    with timer.step("sampling"):
        gen = _samples_for(generator, artifact, sample_dir, n, cfg)
        samples = mesh_files(sample_dir, gen["meshes"][:n])  # read when scored, one at a time
    with timer.step("point clouds"):
        ref_pc, _ = artifact_clouds(artifact, ref_ids, cfg, cfg.seed + 1_000_003, f"{cfg.split} references")
        train_alpha, train_ids = artifact.training_rows(generator.d, include_projected=generator.trains_on_projected)
        n_train = len(train_ids) if cfg.novelty_train is None else min(int(cfg.novelty_train), len(train_ids))
        train_pc, train_kept = artifact_clouds(artifact, train_ids[:n_train], cfg, cfg.seed + 2_000_003, "training shapes") \
            if n_train > 0 else (None, [])
    train_mesh = _lazy_meshes(artifact, [train_ids[i] for i in train_kept])
    extra = {"run_dir": str(run_dir), "split": cfg.split, "d": generator.d, "guidance": generator.guidance,
             "guidance_interval": list(generator.guidance_interval), "samples_key": gen.get("samples_key"),
             "novelty_train_of": len(train_ids), "artifact": str(artifact.root), **efficiency_row(run_dir, artifact.meta, generator.d)}
    out = Path(cfg.out_dir or run_dir / "eval")
    result = evaluate_sets(samples, None, out, None, cfg, {"generator": "model", **extra}, ref_pc=ref_pc, train_pc=train_pc,
                           train_mesh=train_mesh, timer=timer)
    rows = [result]
    if train_pc is not None and len(train_pc):
        with timer.step("novelty"):  # copies: training shapes sampled afresh, the floor of the novelty scale
            copy_ids = [train_ids[i] for i in train_kept[: min(n, len(train_kept))]]
            copy_pc, _ = artifact_clouds(artifact, copy_ids, cfg, cfg.seed + 3_000_003, "copies of training shapes")
            device = None if cfg.device == "auto" else cfg.device
            d_copy = novelty(copy_pc, train_pc, device=device, progress=cfg.progress, threads=cfg.chamfer_threads,
                             resume_dir=Path(cfg.cache_dir) / "chamfer")["distances"]
            result["copies_novelty_median"] = float(np.median(d_copy))
    if cfg.baselines:
        with timer.step("baselines"):
            result["baselines"] = evaluate_baselines(artifact, train_alpha, ref_pc, train_pc, len(samples), out, cfg, train_mesh)
        rows += list(result["baselines"].values())
    if "novelty_median" in result:
        oracle = (result.get("baselines") or {}).get("oracle", {})
        copy = oracle.get("novelty_median", result.get("copies_novelty_median"))
        result["novelty_verdict"] = novelty_verdict(result["novelty_median"], result["heldout_novelty_median"], copy,
                                                    copy_label="the oracle's" if "novelty_median" in oracle else "copies'")
    result["stage_seconds"] = dict(timer.seconds)
    result["seconds"] = float(sum(timer.seconds.values()))
    write_table(rows, out / "metrics", columns=[c for c in QUALITY_COLUMNS if c in result], keys=["generator"],
                caption=_caption(result))
    atomic_write_json(out / "metrics.json", result)
    eff = {k: extra[k] for k in ("representation_dim", "compression_rate", "train_peak_memory_mb", "it_per_s", "train_duration_s", "inference_s_per_object")}
    write_table([eff], out / "efficiency", columns=list(eff))
    gallery = sample_dir / gen["gallery"] if gen.get("gallery") and (sample_dir / gen["gallery"]).is_file() else None
    galleries = {"model: sample gallery": gallery or _render_gallery(samples, out / "gallery.png", "sample")}
    for kind, row in (result.get("baselines") or {}).items():
        galleries[f"{kind}: gallery"] = out / "baselines" / kind / "gallery.png"
    write_report(out, result, galleries, run_dir)
    _print(out)
    print((out / "efficiency.md").read_text())
    print("[evaluate] seconds per stage: " + ", ".join(f"{k} {v:.1f}" for k, v in timer.seconds.items()) + f"; total {result['seconds']:.1f}")
    return result


def _caption(result: dict) -> str:
    """The lines under a run's table: which references, how many training rows novelty searched, the verdict."""
    lines = [f"References: the {result.get('split', '?')} split ({result.get('num_references')} shapes, in neither the basis "
             f"nor training); {result.get('num_samples')} samples per generator."]
    if result.get("novelty_train_rows"):
        of = result.get("novelty_train_of", result["novelty_train_rows"])
        cut = "" if result["novelty_train_rows"] == of else f" of {of} (a cut: not the protocol)"
        lines.append(f"Novelty: each sample's Chamfer distance to its nearest of {result['novelty_train_rows']} training shapes{cut}; "
                     f"novelty ÷ references' is its median over the references' own median.")
    verdict = result.get("novelty_verdict")
    if verdict:
        lines.append(f"Verdict: {verdict['sentence']}")
    return "\n".join(lines)


def _lazy_meshes(artifact, ids: Sequence[str]) -> Callable[[int], trimesh.Trimesh]:
    """mesh(i): the source mesh of ids[i], loaded on first use (the novelty picture needs eight)."""
    cache: dict[int, trimesh.Trimesh] = {}

    def mesh(i: int) -> trimesh.Trimesh:
        if i not in cache:
            got = _source_meshes(artifact.meta, [ids[i]], "training shape", progress=False)[0]
            cache[i] = got if got is not None else trimesh.Trimesh()
        return cache[i]

    return mesh


def evaluate_baselines(artifact, train_alpha: np.ndarray, ref_pc: np.ndarray, train_pc: np.ndarray | None, n: int, out: Path,
                       cfg: EvaluateConfig, train_mesh: Callable[[int], trimesh.Trimesh] | None = None) -> dict[str, dict]:
    """The oracle and the Gaussian-α baseline (spodify.baselines), n shapes each, decoded through the
    run's basis and scored against the same reference clouds; each writes <out>/baselines/<name>/."""
    rows = {}
    for kind in BASELINES:
        # the runs of a λ sweep share artifact, d and references: score each baseline once per process
        key = baseline_key(kind, artifact.content_hash, train_alpha, n, ref_pc, train_pc, cfg)
        if key not in _BASELINE_ROWS:
            alpha = baseline_alpha(kind, train_alpha, n, seed=cfg.seed)
            meshes = decoded_meshes(alpha, artifact)  # decoded as scored, a batch at a time (256³: GBs together)
            r = evaluate_sets(meshes, None, out / "baselines" / kind, None, cfg,
                              {"generator": kind, "split": cfg.split, "d": int(train_alpha.shape[1])},
                              ref_pc=ref_pc, train_pc=train_pc, train_mesh=train_mesh)
            _BASELINE_ROWS[key] = {k: v for k, v in r.items() if k != "protocol"}
            _BASELINE_GALLERIES[key] = _render_gallery(meshes, out / "baselines" / kind / "gallery.png", kind)
        else:
            atomic_write_json(out / "baselines" / kind / "metrics.json", _BASELINE_ROWS[key])
            first = _BASELINE_GALLERIES.get(key)
            if first is not None and first.is_file() and first != out / "baselines" / kind / "gallery.png":
                atomic_write_bytes(out / "baselines" / kind / "gallery.png", first.read_bytes())
        rows[kind] = _BASELINE_ROWS[key]
    return rows


_BASELINE_ROWS: dict[tuple, dict] = {}
_BASELINE_GALLERIES: dict[tuple, Optional[Path]] = {}  # the gallery.png each baseline row was drawn into first
# The EvaluateConfig fields a baseline's scores depend on (in `baseline_key`), and the rest with why not
# (tests/test_cache_keys.py fails on a field in neither).
BASELINE_KEY_FIELDS = ("seed", "n_points", "normalization", "emd", "emd_method", "emd_eps", "max_references", "novelty_train",
                       "num_samples", "split")
BASELINE_KEY_IGNORES = {
    "run_dir": "the run's artifact (content hash), training α and references are in the key",
    "samples": "folders mode: no baselines", "references": "folders mode: no baselines", "train": "folders mode: no baselines",
    "sweep_dir": "each run's artifact, α and references are in the key", "out_dir": "where the rows are written, not what they hold",
    "baselines": "whether baselines run at all", "chamfer_threads": "the same distances on more threads",
    "guidance": "the trained model's sampling, not a baseline's", "guidance_interval": "the trained model's sampling, not a baseline's",
    "guidance_mode": "the trained model's sampling, not a baseline's",
    "device": "the same numbers on another device", "regenerate": "the trained model's samples, not a baseline's",
    "progress": "progress bars", "cache_dir": "where Chamfer matrices are cached (keyed by the clouds' bytes)",
    "workers": "the same clouds from more processes", "mesh_format": "the file format of the trained model's samples",
}


def baseline_key(kind: str, artifact_hash: str, train_alpha: np.ndarray, n: int, refs, train, cfg: EvaluateConfig) -> tuple:
    """What a baseline's scores depend on: its kind, the artifact, the training α (their bytes), n, the
    references and training shapes (count and content digest where they are arrays) and `BASELINE_KEY_FIELDS`."""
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
    validate_config(cfg, "evaluate")
    if cfg.sweep_dir:
        return evaluate_sweep(cfg, evaluate_run)
    if cfg.run_dir:
        return evaluate_run(cfg)
    if cfg.samples and cfg.references:
        return evaluate_folders(cfg)
    raise ValueError("evaluate.py needs run_dir=<training run>, or samples=<dir> references=<dir>, or sweep_dir=<multirun dir>")
