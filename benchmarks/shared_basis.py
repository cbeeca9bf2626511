"""What a shared basis costs each category (issue 28): one basis fitted across chairs, airplanes and
tables (data=multi) against each category's own basis (data=<family>), at d = 512 and d = 1000.

For the test shapes of each category (the same shapes in both artifacts: the multi artifact draws its
validation and test splits per category with the same seed, so they equal the single-family splits),
the shape's α through the basis is decoded (marching cubes at g(0)) and compared with its source mesh:
Chamfer (unit-box frame, `--points` surface samples each, `spodify.pipeline.reconstruct.compare_meshes`),
IoU, and the share of reconstructions in one piece. Both artifacts come from the same coefficient
store (the rows are encoded once). A row per (category, d, basis), printed as Markdown and written to
--out as JSON.

    python benchmarks/shared_basis.py --num-shapes 3000 --max-shapes 100            # the must-show table
    python benchmarks/shared_basis.py --num-shapes 60 --resolution 32 --d 16 48 --max-shapes 6   # a smoke run
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def build(families: list[str], num_shapes: int, resolution: int, max_rank: int, select_n, cache: str, workers: int):
    from spodify.config import DataConfig, EncoderConfig
    from spodify.encoder.artifact import SpectralArtifact
    from spodify.pipeline.prepare import prepare_artifact

    enc = EncoderConfig(resolution=resolution, max_rank=max_rank, workers=workers, pictures=False)
    shared_cfg = DataConfig(
        name="multi", source="multi", families=families, num_shapes=num_shapes, select="random", select_n=select_n
    )
    shared = SpectralArtifact.load(prepare_artifact(shared_cfg, enc, cache))
    own = {}
    for fam in families:
        cfg = DataConfig(
            name=fam, source="procedural", family=fam, num_shapes=num_shapes, select="random", select_n=select_n
        )
        own[fam] = SpectralArtifact.load(prepare_artifact(cfg, enc, cache))
    return shared, own


def rows_for(
    artifact, category: str, label: int | None, ds: list[int], max_shapes: int, points: int, basis: str
) -> list[dict]:
    from spodify.config import DataConfig, config_from_record
    from spodify.data.sources import list_sources
    from spodify.pipeline.reconstruct import reconstruct_sources

    ids = artifact.split_ids("test")
    if label is not None:
        ids = [i for i, lab in zip(ids, artifact.labels("test")) if int(lab) == label]
    ids = ids[:max_shapes]
    alpha_all, all_ids = artifact.rows("test")
    alphas = {i: alpha_all[all_ids.index(i)] for i in ids}
    data = config_from_record(DataConfig, artifact.meta["data"])
    by_id = {s.id: s for s in list_sources(data)}
    out = []
    for d in ds:
        if d > artifact.rank:
            print(f"[shared_basis] {basis} basis of {category}: rank {artifact.rank} < d={d}, skipped")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            rows = reconstruct_sources(
                [by_id[i] for i in ids],
                artifact,
                d,
                Path(tmp),
                alphas=alphas,
                split="test",
                mesh_format="ply",
                n_points=points,
                progress=False,
            )
            single = _single_component_share(rows)  # inside: the reconstructions live in tmp
        cd = np.array([r["chamfer"] for r in rows if "chamfer" in r and np.isfinite(r["chamfer"])])
        out.append(
            {
                "category": category,
                "d": d,
                "basis": basis,
                "fit_rows_of_category": _fit_rows(artifact, label),
                "fit_rows_total": len(artifact.ids),
                "shapes": len(rows),
                "chamfer_mean": float(cd.mean()) if len(cd) else None,
                "chamfer_median": float(np.median(cd)) if len(cd) else None,
                "iou_mean": float(np.mean([r.get("iou", 0.0) for r in rows])),
                "single_component": single,
                "seconds": time.perf_counter() - t0,
            }
        )
        print(
            f"[shared_basis] {category} d={d} {basis}: CD mean {out[-1]['chamfer_mean']:.3e}, one piece {single:.1f} %"
        )
    return out


def _fit_rows(artifact, label):
    return int(len(artifact.ids) if label is None else int((artifact.labels("fit") == label).sum()))


def _single_component_share(rows: list[dict]) -> float:
    import trimesh

    from spodify.metrics import mesh_components

    ok = [r for r in rows if r.get("file")]
    ones = 0
    for r in ok:  # read back before the temporary folder goes: reconstruct_sources saved each reconstruction
        try:
            ones += int(mesh_components(trimesh.load(r["file"], force="mesh", process=False))["n_components"] == 1)
        except Exception:  # noqa: BLE001 — a missing file counts as not one piece
            pass
    return 100.0 * ones / max(1, len(rows))


def table(rows: list[dict]) -> str:
    lines = [
        "| category | d | basis | fit rows (category / all) | test shapes | CD mean ×10³ | CD median ×10³ | IoU | single component % |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['category']} | {r['d']} | {r['basis']} | {r['fit_rows_of_category']} / {r['fit_rows_total']} | {r['shapes']} | "
            f"{1e3 * (r['chamfer_mean'] or float('nan')):.3f} | {1e3 * (r['chamfer_median'] or float('nan')):.3f} | "
            f"{r['iou_mean']:.3f} | {r['single_component']:.1f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--families", nargs="+", default=["chairs", "airplanes", "tables"])
    ap.add_argument("--num-shapes", type=int, default=3000, help="shapes of each family")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--d", type=int, nargs="+", default=[512, 1000])
    ap.add_argument("--select-n", type=int, default=None, help="fit rows of every basis (null: min(1000, candidates))")
    ap.add_argument("--max-shapes", type=int, default=100, help="test shapes per category")
    ap.add_argument("--points", type=int, default=20000, help="surface samples per mesh for the Chamfer distance")
    ap.add_argument("--cache", default=".cache")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/results/shared_basis.json")
    a = ap.parse_args(argv)
    shared, own = build(a.families, a.num_shapes, a.resolution, max(a.d), a.select_n, a.cache, a.workers)
    rows = []
    for fam in a.families:
        rows += rows_for(shared, fam, shared.category_index(fam), a.d, a.max_shapes, a.points, "shared")
        rows += rows_for(own[fam], fam, None, a.d, a.max_shapes, a.points, "own")
    rows.sort(key=lambda r: (a.families.index(r["category"]), r["d"], r["basis"] != "shared"))
    text = table(rows)
    print(text)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"args": vars(a), "rows": rows, "table": text}, indent=1))
    print(f"[shared_basis] wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
