"""Reconstruction through the spectral basis: `generate.py mode=reconstruct`.

Each shape goes mesh → α (its stored row for the basis shapes, or α = C V_d by
projection for held-out shapes and `inputs=`) → first d features → mesh, and is
compared with its source in the normalised frame:

  chamfer   PointFlow's definition (mean squared nearest-neighbour distance both
            ways, summed; `spodify.metrics.chamfer_distance`) on `n_points` area-uniform
            surface samples, after scaling both meshes by 1/(1 − 2·pad) so that the
            source spans the unit box
  iou       volumetric IoU of the two insides (winding number > ½) on 32 768
            uniform points in the cube
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import trimesh
from tqdm.auto import tqdm

from spodify.config import GenerateConfig, cfg_value
from spodify.data.meshio import MeshError, save_mesh
from spodify.data.sources import ShapeSource, folder_sources, list_sources
from spodify.encoder.artifact import SPLITS, SpectralArtifact
from spodify.encoder.basis import project
from spodify.encoder.decode import SpectralDecoder
from spodify.encoder.encode import encode_mesh
from spodify.encoder.normalize import normalization_transform
from spodify.encoder.sdf import winding_number
from spodify.io import atomic_write_json
from spodify.metrics.chamfer import chamfer_distance
from spodify.pipeline.prepare import prepare_artifact

log = logging.getLogger(__name__)


def compare_meshes(
    source: trimesh.Trimesh, recon: trimesh.Trimesh | None, unit_scale: float, n_points: int = GenerateConfig.n_points, iou_points: int = 32768, seed: int = 0
) -> dict:
    """Chamfer (unit-box frame, `n_points` per surface) and volumetric IoU (`iou_points` in the cube)."""
    if recon is None or len(recon.faces) == 0:
        return {"chamfer": float("nan"), "iou": 0.0, "empty": True}
    rng = np.random.default_rng(seed)
    pa = trimesh.sample.sample_surface(source, n_points, seed=rng)[0] * unit_scale
    pb = trimesh.sample.sample_surface(recon, n_points, seed=rng)[0] * unit_scale
    q = rng.uniform(-0.5, 0.5, size=(iou_points, 3))
    ia = winding_number(source.vertices, source.faces, q) > 0.5
    ib = winding_number(recon.vertices, recon.faces, q) > 0.5
    union = np.logical_or(ia, ib).sum()
    iou = float(np.logical_and(ia, ib).sum() / union) if union else 0.0
    return {"chamfer": chamfer_distance(pa, pb), "iou": iou, "empty": False}


def input_ids(files: list[str]) -> list[str]:
    """One id per input file, unique among them: the file's stem, or where stems collide
    (a/x.obj, b/x.obj) the path's folders too, joined by '_' (a_x, b_x); a path given twice gets '-2', '-3'."""
    parts = [tuple(x for x in Path(f).with_suffix("").parts if x not in ("/", "\\", "..", ".")) for f in files]
    ids: list[str] = []
    for i, p in enumerate(parts):
        for depth in range(1, len(p) + 1):
            cand = "_".join(p[-depth:])
            if all(q[-depth:] != p[-depth:] for j, q in enumerate(parts) if j != i and q != p):
                break
        ids.append(cand)
    seen: dict[str, int] = {}
    for i, sid in enumerate(ids):
        seen[sid] = seen.get(sid, 0) + 1
        if seen[sid] > 1:
            ids[i] = f"{sid}-{seen[sid]}"
    return ids


def _input_sources(inputs: str) -> list[ShapeSource]:
    p = Path(inputs)
    if p.is_dir():
        return folder_sources(str(p))
    files = [f for f in (s.strip() for s in inputs.split(",")) if f]
    return [ShapeSource(id=sid, path=f) for sid, f in zip(input_ids(files), files)]


def reconstruct_sources(
    sources: list[ShapeSource],
    artifact: SpectralArtifact,
    d: int,
    out_dir: Path,
    alphas: dict[str, np.ndarray] | None = None,
    split: str = "",
    mesh_format: str = "obj",
    n_points: int = GenerateConfig.n_points,
    progress: bool = True,
) -> list[dict]:
    """Reconstruct each source from d features (given α, or projected) and compare."""
    settings = artifact.meta["row_settings"]
    pad = settings["pad"]
    V = artifact.basis(d)
    decoder = SpectralDecoder(artifact, d)
    rows = []
    for src in tqdm(sources, desc=f"reconstruct d={d}", disable=not progress, unit="mesh"):
        try:
            mesh = src.load()
            t = normalization_transform(mesh.vertices, pad)
            source_n = trimesh.Trimesh(t.apply(mesh.vertices), mesh.faces, process=False)
            if alphas is not None and src.id in alphas:
                alpha = alphas[src.id][:d]
            else:
                alpha = project(encode_mesh(mesh, settings)[0][None], V)[0]
        except MeshError as exc:
            rows.append({"id": src.id, "source": src.label, "split": split, "error": exc.reason})
            log.warning("skipped %s: %s", src.label, exc.reason)
            continue
        recon = decoder.meshes(alpha[None])[0]
        row = {"id": src.id, "source": src.label, "split": split}
        row.update(compare_meshes(source_n, recon, 1.0 / (1.0 - 2.0 * pad), n_points=n_points))
        if recon is not None:
            row["file"] = str(save_mesh(recon, out_dir / f"{src.id}.{mesh_format}"))
        rows.append(row)
    return rows


def _summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if "chamfer" in r and not r.get("empty")]
    return {
        "count": len(rows),
        "reconstructed": len(ok),
        "failed": len(rows) - len(ok),
        "mean_chamfer": float(np.mean([r["chamfer"] for r in ok])) if ok else float("nan"),
        "median_chamfer": float(np.median([r["chamfer"] for r in ok])) if ok else float("nan"),
        "mean_iou": float(np.mean([r["iou"] for r in ok])) if ok else float("nan"),
    }


def run_reconstruct(cfg) -> Path:
    """generate.py mode=reconstruct: build/reuse the artifact, reconstruct, write meshes + JSON."""
    t0 = time.perf_counter()
    art_dir = prepare_artifact(cfg.data, cfg.encoder, cfg.paths.cache_dir)
    artifact = SpectralArtifact.load(art_dir)
    d = artifact.check_d(min(cfg.d, artifact.rank))
    if d < cfg.d:
        print(f"[reconstruct] d={cfg.d} exceeds the basis rank {artifact.rank}; using d={d}")
    out_dir = Path(cfg.out_dir or "reconstructions")
    out_dir.mkdir(parents=True, exist_ok=True)
    fmt = cfg.mesh_format
    n_points = int(cfg_value(cfg, "n_points", GenerateConfig.n_points))
    if cfg.inputs:
        rows = reconstruct_sources(_input_sources(cfg.inputs), artifact, d, out_dir, split="inputs", mesh_format=fmt, n_points=n_points)
    else:
        by_id = {s.id: s for s in list_sources(cfg.data)}
        k = cfg.get("max_shapes") if hasattr(cfg, "get") else getattr(cfg, "max_shapes", None)
        rows = []
        for split in SPLITS:  # fit: α = UΣ; the others projected, α = C V
            alpha, ids = artifact.rows(split)
            rows += reconstruct_sources([by_id[i] for i in ids[:k]], artifact, d, out_dir, dict(zip(ids, alpha)), split, fmt, n_points)
    splits = sorted({r["split"] for r in rows})
    result = {
        "artifact": str(art_dir),
        "d": d,
        "rank": artifact.rank,
        "resolution": artifact.meta["resolution"],
        "n_points": n_points,
        "iou_points": 32768,
        "chamfer_definition": "PointFlow: mean squared NN distance both ways, summed; source scaled to the unit box",
        "summary": {s: _summary([r for r in rows if r["split"] == s]) for s in splits},
        "shapes": rows,
        "seconds": time.perf_counter() - t0,
    }
    atomic_write_json(out_dir / "reconstruction.json", result)
    for s, summ in result["summary"].items():
        print(f"[reconstruct] {s}: {summ['reconstructed']}/{summ['count']} shapes, mean Chamfer {summ['mean_chamfer']:.3g}, mean IoU {summ['mean_iou']:.3f}")
    print(f"[reconstruct] wrote {out_dir}/reconstruction.json")
    return out_dir
