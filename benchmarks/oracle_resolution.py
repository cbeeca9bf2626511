"""The oracle at R = 64, 128, 256 (issue 24): what the representation keeps of a chair, through the basis.

For each resolution R and limiter scale k, an artifact of the embedded chairs is built (or reused:
the coefficient store and the artifact are content-keyed): `--num-shapes` chairs, 8 % validation and
8 % test references, the basis fitted on `--select-n` random training chairs. The first
`--max-shapes` **validation** chairs (the split settings are chosen on; in neither the basis nor
training) are projected onto the basis (α = C V, the artifact's stored rows), decoded from their first
d features for each d (inverse DWT, marching cubes at g(0)) and compared with their source meshes:

  single %      reconstructions in one connected component (the source chairs: 100 %)
  floaters %    reconstructions with a component under 1 % of the area
  CD ×10³       Chamfer to the source in the unit box, `--points` surface samples each (20 000:
                at 2048 the Chamfer stops seeing thin parts)
  IoU           volumetric IoU against the source (winding numbers at 32 768 points in the cube)
  decode s      seconds per reconstruction (decode + comparison)

and per (R, k) the encode seconds per chair (wall, `--workers` processes) and the disk of one full row
(m float32) against one α row (d_max float32).

    python benchmarks/oracle_resolution.py --resolutions 64 128 256 --k 1 8 --d 256 512 1000
    python benchmarks/oracle_resolution.py --resolutions 32 --k 1 --d 8 16 --num-shapes 60 --select-n 30 --max-shapes 4   # smoke

`--artifacts DIR …` scores existing artifacts instead of building them (R, k and n read from each
one's meta.json), e.g. the default's and the paper setting's over the same 10 000 chairs: their
validation chairs are the same ids, so the rows are paired.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def build(resolution: int, k: float, num_shapes: int, select_n: int, max_rank: int, cache: str, workers: int):
    from spodify.config import DataConfig, EncoderConfig
    from spodify.encoder.artifact import SpectralArtifact
    from spodify.pipeline.prepare import prepare_artifact

    enc = EncoderConfig(resolution=resolution, tanh_scale=k, max_rank=max_rank, workers=workers, pictures=False)
    data = DataConfig(
        name="chairs",
        family="chairs",
        num_shapes=num_shapes,
        select="random",
        select_n=select_n,
        validation_fraction=0.08,
        test_fraction=0.08,
    )
    t0 = time.perf_counter()
    art = SpectralArtifact.load(prepare_artifact(data, enc, cache))
    return art, time.perf_counter() - t0, row_seconds(enc, cache)


def existing(path: str, cache: str):
    """An artifact built elsewhere (train.py): the artifact, 0 s of preparation, its store's seconds per row."""
    from spodify.config import EncoderConfig, config_from_record
    from spodify.encoder.artifact import SpectralArtifact

    art = SpectralArtifact.load(Path(path))
    enc_meta = art.meta["encoder"]
    enc = config_from_record(EncoderConfig, enc_meta)
    return art, 0.0, row_seconds(enc, cache)


def row_seconds(enc, cache: str) -> float:
    """Mean seconds of one `encode_mesh` (one process) over every row of this encoder's store."""
    from spodify.encoder.encode import store_for

    infos = sorted((store_for(enc, cache).root / "rows").glob("*/[!.]*.json"))
    secs = [json.loads(p.read_text()).get("seconds") for p in infos]
    secs = [s for s in secs if s is not None]
    return float(np.mean(secs)) if secs else float("nan")


def oracle_rows(art, ds: list[int], max_shapes: int, points: int) -> list[dict]:
    import trimesh

    from spodify.config import DataConfig, config_from_record
    from spodify.data.sources import list_sources
    from spodify.metrics import mesh_components
    from spodify.pipeline.reconstruct import reconstruct_sources

    alpha_all, all_ids = art.rows("validation")
    ids = all_ids[:max_shapes]
    alphas = {i: alpha_all[j] for j, i in enumerate(ids)}
    data = config_from_record(DataConfig, art.meta["data"])
    by_id = {s.id: s for s in list_sources(data)}
    out = []
    for d in ds:
        if d > art.rank:
            print(f"[oracle_resolution] rank {art.rank} < d = {d}: skipped", flush=True)
            continue
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            rows = reconstruct_sources(
                [by_id[i] for i in ids], art, d, Path(tmp), alphas=alphas, split="validation",
                mesh_format="ply", n_points=points, progress=True,
            )  # fmt: skip
            seconds = (time.perf_counter() - t0) / max(1, len(rows))
            one_piece, floating = [], []  # per chair, in `ids` order: paired comparisons between rows
            for r in rows:  # read back before the temporary folder goes
                if not r.get("file"):
                    one_piece.append(False)
                    floating.append(True)
                    continue
                comp = mesh_components(trimesh.load(r["file"], force="mesh", process=False))
                one_piece.append(comp["n_components"] == 1)
                floating.append(comp["n_floaters"] > 0)
            single, floaters = sum(one_piece), sum(floating)
        cd = np.array([r["chamfer"] for r in rows if np.isfinite(r.get("chamfer", np.nan))])
        out.append(
            {
                "d": d,
                "shapes": len(rows),
                "single": 100.0 * single / max(1, len(rows)),
                "floaters": 100.0 * floaters / max(1, len(rows)),
                "cd_mean": float(cd.mean()) if len(cd) else float("nan"),
                "cd_median": float(np.median(cd)) if len(cd) else float("nan"),
                "iou": float(np.mean([r.get("iou", 0.0) for r in rows])),
                "decode_s": seconds,
                "one_piece": [bool(x) for x in one_piece],
            }
        )
        print(f"[oracle_resolution] d = {d}: one piece {out[-1]['single']:.0f} %, IoU {out[-1]['iou']:.3f}", flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--k", type=float, nargs="+", default=[1.0, 8.0], help="limiter scales k of g = ½ tanh(k f) − ½")
    ap.add_argument("--d", type=int, nargs="+", default=[256, 512, 1000])
    ap.add_argument("--num-shapes", type=int, default=1250, help="chairs in each artifact (8 %% validation, 8 %% test)")
    ap.add_argument(
        "--select-n",
        type=int,
        nargs="+",
        default=[1000],
        help="fit rows of the basis (several: one artifact each, the same validation chairs)",
    )
    ap.add_argument("--max-shapes", type=int, default=100, help="validation chairs decoded per (R, k, d)")
    ap.add_argument("--points", type=int, default=20000, help="surface samples per mesh for the Chamfer distance")
    ap.add_argument("--cache", default=".cache")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/results/oracle_resolution.json")
    ap.add_argument(
        "--artifacts", nargs="*", default=[], help="existing artifact directories to score instead of building"
    )
    a = ap.parse_args(argv)
    results = []
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    jobs = [("artifact", p) for p in a.artifacts] or [
        ("build", j) for j in ((R, k, n) for R in a.resolutions for k in a.k for n in a.select_n)
    ]
    for kind, job in jobs:
        if kind == "build":
            R, k, n = job
            art, prep_s, per_row = build(R, k, a.num_shapes, n, max(a.d), a.cache, a.workers)
        else:
            art, prep_s, per_row = existing(job, a.cache)
            enc_meta = art.meta["encoder"]
            R, k, n = int(enc_meta["resolution"]), float(enc_meta["tanh_scale"]), int(art.meta["num_fit"])
        m = art.num_coefficients
        base = {"R": R, "k": k, "n": n, "m": m, "rank": art.rank, "prepare_s": prep_s, "encode_s_per_chair": per_row}
        base["encode_wall_s"] = float(art.meta.get("encode_seconds", float("nan")))  # this artifact's missing rows
        base["svd_s"] = float(art.meta.get("svd_seconds", float("nan")))
        base["full_row_mb"] = 4 * m / 2**20
        alpha_bytes = np.dtype(
            art.meta.get("storage", {}).get("alpha_dtype", "float32")
        ).itemsize  # float64 in alpha mode
        base["alpha_row_kb"] = alpha_bytes * art.rank / 2**10
        for row in oracle_rows(art, a.d, a.max_shapes, a.points):
            results.append(dict(base, **row))
        # after each (R, k, n), so that a stopped run keeps what it measured
        out.write_text(json.dumps({"args": vars(a), "rows": results}, indent=1))
    lines = [
        "| R | k | n | d | shapes | single % | floaters % | CD mean ×10³ | CD median ×10³ | IoU | decode s | encode s/chair | full row MB | α row KB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['R']} | {r['k']:g} | {r.get('n', '')} | {r['d']} | {r['shapes']} | {r['single']:.0f} | {r['floaters']:.0f} | "
            f"{1e3 * r['cd_mean']:.3f} | {1e3 * r['cd_median']:.3f} | {r['iou']:.3f} | {r['decode_s']:.2f} | "
            f"{r['encode_s_per_chair']:.3f} | {r['full_row_mb']:.2f} | {r['alpha_row_kb']:.1f} |"
        )
    print("\n".join(lines))
    out.write_text(json.dumps({"args": vars(a), "rows": results, "table": "\n".join(lines)}, indent=1))
    print(f"[oracle_resolution] wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
