"""evaluate.py for a class-conditional run (issue 28): the metric table per category and for the mixture,
plus the confusion check.

For each category c of the artifact: n_c samples asked for as c (n_c = its references in the split,
or num_samples each), scored against c's references only, beside c's own oracle and Gaussian rows
(fitted to c's training rows); novelty against c's training rows. The mixture row scores all samples
together (each category in its share of the references, the data's proportions) against all
references, with the oracle and Gaussian of every training row. Every sample is then classified by
its nearest reference (`spodify.metrics.categories`): `category_accuracy` per category and overall.

Written under <run>/eval/: metrics.json (the mixture's metrics at the top level, `per_category`
{name: metrics + baselines + category_accuracy}, `category_accuracy`, `confusion`), metrics.md/csv
(one row per category and generator, then the mixture's), per_category/<name>/ (each category's
evaluate_sets outputs), and the samples in <run>/samples_by_category/<name>/ (meshes, gallery.png).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from spodify.io import atomic_write_json
from spodify.pipeline.mesh_sets import LazyMeshes, mesh_files
from spodify.timing import Stopwatch


def split_references(
    ids: list[str], labels: np.ndarray, num_categories: int, cap: int | None = None
) -> dict[int, list[str]]:
    """The ids of one reference split by category label (in split order), each capped at `cap`."""
    out: dict[int, list[str]] = {}
    for k in range(num_categories):
        mine = [i for i, lab in zip(ids, labels) if int(lab) == k]
        out[k] = mine[:cap] if cap else mine
    return out


def _category_samples(generator, artifact, sample_dir: Path, n: int, label: int, cfg) -> dict:
    """generation.json of n samples asked for as `label`, drawn again unless made the same way (samples_key)."""
    import json

    import torch

    from spodify.pipeline.evaluate import SAMPLE_BATCH
    from spodify.pipeline.generate import generate_samples, samples_key

    labels = torch.full((n,), int(label), dtype=torch.long)
    key = samples_key(generator, n, SAMPLE_BATCH, cfg.seed, dict(generator.sampler), labels)
    gen_path = sample_dir / "generation.json"
    gen = json.loads(gen_path.read_text()) if gen_path.exists() else {}
    if cfg.regenerate or gen.get("samples_key") != key or "meshes" not in gen:
        gen = generate_samples(
            generator,
            artifact,
            sample_dir,
            num_samples=n,
            batch_size=SAMPLE_BATCH,
            seed=cfg.seed,
            sampler=dict(generator.sampler),
            mesh_format=cfg.mesh_format,
            progress=cfg.progress,
            category=int(label),
        )
    return gen


def evaluate_run_per_category(
    cfg, generator, artifact, run_dir: Path, timer: Stopwatch | None = None
) -> dict[str, Any]:
    """The per-category protocol of a conditional run (module docstring); returns metrics.json's contents."""
    from spodify.metrics.categories import classify_samples
    from spodify.pipeline.evaluate import (
        QUALITY_COLUMNS,
        _lazy_meshes,
        _print,
        artifact_clouds,
        efficiency_row,
        evaluate_baselines,
        evaluate_sets,
        write_report,
        write_table,
    )

    timer = timer or Stopwatch()
    cats = artifact.categories
    K = len(cats)
    refs = split_references(artifact.split_ids(cfg.split), artifact.labels(cfg.split), K, cfg.max_references)
    if not any(refs.values()):
        raise ValueError(f"the artifact {artifact.root} has no {cfg.split} shapes")
    train_alpha, train_ids = artifact.training_rows(generator.d, include_projected=generator.trains_on_projected)
    train_labels = artifact.training_labels(include_projected=generator.trains_on_projected)
    out = Path(cfg.out_dir or run_dir / "eval")
    device = None if cfg.device == "auto" else cfg.device
    search = dict(
        device=device, progress=cfg.progress, threads=cfg.chamfer_threads, resume_dir=Path(cfg.cache_dir) / "chamfer"
    )

    per: dict[str, dict] = {}
    rows: list[dict] = []
    sample_sets: list[LazyMeshes] = []  # each category's sample files, read when scored
    all_asked: list[int] = []
    ref_clouds, ref_labels, train_clouds, train_kept_ids, galleries = [], [], [], [], {}
    for k, name in enumerate(cats):
        if not refs[k]:
            continue
        n_k = int(cfg.num_samples or len(refs[k]))
        sample_dir = run_dir / "samples_by_category" / name
        with timer.step("sampling"):
            gen = _category_samples(generator, artifact, sample_dir, n_k, k, cfg)
            samples = mesh_files(sample_dir, gen["meshes"][:n_k])  # read when scored, one at a time
        with timer.step("point clouds"):
            ref_pc, _ = artifact_clouds(artifact, refs[k], cfg, cfg.seed + 1_000_003, f"{cfg.split} references: {name}")
            mine = [i for i, lab in zip(train_ids, train_labels) if int(lab) == k]
            n_train = len(mine) if cfg.novelty_train is None else min(int(cfg.novelty_train), len(mine))
            train_pc, kept = (
                artifact_clouds(artifact, mine[:n_train], cfg, cfg.seed + 2_000_003, f"training shapes: {name}")
                if n_train > 0
                else (None, [])
            )
        train_mesh = _lazy_meshes(artifact, [mine[i] for i in kept])
        extra = {
            "generator": "model",
            "category": name,
            "split": cfg.split,
            "d": generator.d,
            "guidance": generator.guidance,
            "guidance_mode": generator.guidance_mode,
            "samples_key": gen.get("samples_key"),
        }
        res = evaluate_sets(
            samples,
            None,
            out / "per_category" / name,
            None,
            cfg,
            extra,
            ref_pc=ref_pc,
            train_pc=train_pc,
            train_mesh=train_mesh,
            timer=timer,
        )
        if cfg.baselines:
            with timer.step("baselines"):
                alpha_k = train_alpha[np.asarray(train_labels) == k]
                res["baselines"] = evaluate_baselines(
                    artifact, alpha_k, ref_pc, train_pc, n_k, out / "per_category" / name, cfg, train_mesh
                )
        per[name] = res
        rows.append(res)
        rows += [{**b, "category": name} for b in (res.get("baselines") or {}).values()]
        sample_sets.append(samples)
        all_asked += [k] * len(samples)
        ref_clouds.append(ref_pc)
        ref_labels += [k] * len(ref_pc)
        if train_pc is not None and len(train_pc):
            train_clouds.append(train_pc)
            train_kept_ids += [mine[i] for i in kept]
        if gen.get("gallery"):
            galleries[f"{name}: sample gallery"] = sample_dir / gen["gallery"]

    all_samples = LazyMeshes.concat(sample_sets)
    ref_all = np.concatenate(ref_clouds)
    train_all = np.concatenate(train_clouds) if train_clouds else None
    with timer.step("classifier"):  # every sample's nearest reference among all categories' references
        from spodify.pipeline.evaluate import pointclouds

        s_pc, s_keep = pointclouds(
            all_samples, cfg.n_points, cfg.seed, cfg.normalization, "points: samples (classifier)"
        )
        cls = classify_samples(s_pc, [all_asked[i] for i in s_keep], ref_all, ref_labels, cats, **search)
    for name in per:
        per[name]["category_accuracy"] = cls["per_category"][name]
    mixture_extra = {
        "generator": "model",
        "category": "mixture",
        "split": cfg.split,
        "d": generator.d,
        "guidance": generator.guidance,
        "guidance_mode": generator.guidance_mode,
        "run_dir": str(run_dir),
        "artifact": str(artifact.root),
        **efficiency_row(run_dir, artifact.meta, generator.d),
    }
    result = evaluate_sets(
        all_samples,
        None,
        out / "mixture",
        None,
        cfg,
        mixture_extra,
        ref_pc=ref_all,
        train_pc=train_all,
        train_mesh=_lazy_meshes(artifact, train_kept_ids),
        timer=timer,
    )
    if cfg.baselines:
        with timer.step("baselines"):
            result["baselines"] = evaluate_baselines(
                artifact,
                train_alpha,
                ref_all,
                train_all,
                len(all_samples),
                out / "mixture",
                cfg,
                _lazy_meshes(artifact, train_kept_ids),
            )
    rows.append(result)
    rows += [{**b, "category": "mixture"} for b in (result.get("baselines") or {}).values()]
    result.update(
        per_category=per,
        category_accuracy=cls["accuracy"],
        confusion=cls["confusion"],
        categories=list(cats),
        stage_seconds=dict(timer.seconds),
        seconds=float(sum(timer.seconds.values())),
    )
    cols = ["category_accuracy"] + [c for c in QUALITY_COLUMNS if c in result]
    caption = (
        f"References: the {cfg.split} split of each category (in neither the basis nor training); each category's "
        f"samples asked for as that category and scored against its references, beside its own oracle and Gaussian; "
        f"the mixture: all samples against all references. category_accuracy: % of a category's samples whose nearest "
        f"reference (Chamfer) is of that category (mixture row: over all samples)."
    )
    for r in rows:
        if r.get("generator") == "model" and r.get("category") != "mixture":
            r["category_accuracy"] = per[r["category"]]["category_accuracy"]
    write_table(
        [
            {**r, "category_accuracy": r.get("category_accuracy", "") if r.get("generator") == "model" else ""}
            for r in rows
        ],
        out / "metrics",
        columns=cols,
        keys=["category", "generator"],
        caption=caption,
    )
    atomic_write_json(out / "metrics.json", result)
    write_report(out, result, galleries, run_dir)
    _print(out)
    print(
        "[evaluate] category accuracy: "
        + ", ".join(f"{n} {v:.1f} %" for n, v in cls["per_category"].items() if v is not None)
        + f"; all {cls['accuracy']:.1f} %"
    )
    return result


__all__ = ["evaluate_run_per_category", "split_references"]
