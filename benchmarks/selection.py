"""Representative selection: what it costs, and whether it buys a better basis.

    python benchmarks/selection.py --timing [--sizes 100 200 400] [--device cpu]
    python benchmarks/selection.py --projection [--num-shapes 300] [--resolution 64]
                                   [--n 30 60] [--seeds 0 1 ... 9] [--check-artifact]

--timing      cost of each stage on N procedural chairs (surface clouds, Chamfer matrix,
              diffusion maps, k-means), a least-squares a·N² fit of the Chamfer time and
              its extrapolation to ShapeNet sizes. Nothing is cached between sizes.
--projection  the paper's claim: a basis fitted on n cluster representatives represents
              the rest of the collection better than one fitted on n random shapes.
              The collection (procedural chairs, data seed 0) is encoded once into a
              store under --cache; the Chamfer matrix is computed once (cached like
              `data.select=cluster` caches it); then for every n and selection seed s:
                cluster: spodify.selection.cluster_selection(D, n, seed=s, epsilon=rule)
                         for each --bandwidth rule (knn: the default; median)
                random:  the n ids encode.select_fit_ids picks for data.select=random
                         (numpy default_rng(s + 1).choice)
              the basis is fitted on the n selected rows (full rank, as prepare_artifact
              does) and every other row C is projected: relative error ‖C − C V Vᵀ‖ / ‖C‖.
              Reported: pooled sqrt(Σ‖C − CVVᵀ‖² / Σ‖C‖²) (the artifact's
              reconstruction_error.csv rel_l2_heldout at d = rank), the mean and the
              maximum of the per-shape errors, and the pooled residual relative to
              the rows' spread around the mean row; each as mean ± std over seeds.
--check-artifact  also builds one artifact with prepare_artifact(select=cluster) and
              checks that its rel_l2_heldout equals the direct computation.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _threads(n: int) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", str(n))
    import torch

    torch.set_num_threads(n)


# --------------------------------------------------------------------------- #
# timing
# --------------------------------------------------------------------------- #
def run_timing(sizes: list[int], device: str | None, n_points: int) -> list[dict]:
    from spodify.data.procedural import generate_shape
    from spodify.selection import chamfer_matrix, diffusion_maps, kmeans_representatives, surface_clouds

    rows = []
    for N in sizes:
        keys = [f"chairs-{i:05d}" for i in range(N)]
        t0 = time.perf_counter()
        X = surface_clouds(keys, lambda i: generate_shape("chairs", i, 0), n_points, cache_dir=None, progress=False)
        t_clouds = time.perf_counter() - t0
        t0 = time.perf_counter()
        D, _ = chamfer_matrix(X, keys, cache_dir=None, device=device, progress=True)
        t_cd = time.perf_counter() - t0
        t0 = time.perf_counter()
        dm = diffusion_maps(D)
        t_dm = time.perf_counter() - t0
        t0 = time.perf_counter()
        kmeans_representatives(dm.coordinates, max(2, N // 10), seed=0)
        t_km = time.perf_counter() - t0
        pairs = N * (N - 1) // 2
        row = dict(N=N, pairs=pairs, clouds_s=t_clouds, chamfer_s=t_cd, ms_per_pair=1e3 * t_cd / pairs, dmap_s=t_dm, kmeans_s=t_km,
                   load_1min=os.getloadavg()[0])  # this machine is shared: a load above the core count slows every stage
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def print_timing(rows: list[dict], device: str) -> None:
    N = np.array([r["N"] for r in rows], dtype=float)
    cd = np.array([r["chamfer_s"] for r in rows])
    dm = np.array([r["dmap_s"] for r in rows])
    a = float((cd * N**2).sum() / (N**4).sum())  # least squares of cd ≈ a N²
    b = float((dm * N**3).sum() / (N**6).sum())  # eigh ≈ b N³ (dense; pessimistic for small N)
    print(f"\n### Selection cost, procedural chairs, 2048 points per cloud, device={device}\n")
    print(f"{os.cpu_count()} cores; torch threads {__import__('torch').get_num_threads()}\n")
    print("| N | pairs | clouds (s) | Chamfer (s) | ms / pair | diffusion maps (s) | k-means n=N/10 (s) | load (1 min) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['N']} | {r['pairs']} | {r['clouds_s']:.1f} | {r['chamfer_s']:.1f} | {r['ms_per_pair']:.2f} | {r['dmap_s']:.2f} | {r['kmeans_s']:.2f} | {r['load_1min']:.1f} |")
    print(f"\nChamfer fit: t ≈ {a:.3e} · N² s; diffusion maps ≈ {b:.3e} · N³ s. Extrapolated:\n")
    print("| N | Chamfer | diffusion maps |")
    print("|---:|---:|---:|")
    for n in (1000, 4045, 6778, 10000, 50000):
        t, e = a * n * n, b * n**3
        print(f"| {n} | {_hms(t)} | {_hms(e)} |")


def _hms(s: float) -> str:
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


# --------------------------------------------------------------------------- #
# projection error: cluster vs random
# --------------------------------------------------------------------------- #
def projection_errors(C: np.ndarray, sq: np.ndarray, fit: np.ndarray) -> dict:
    """Fit the basis on rows `fit` of C (full rank), project all other rows.

    "of_variation" divides the pooled residual by the rows' spread around the
    collection's mean row instead of by their norm: most of ‖C‖ is the part every
    shape shares (with k = 1 the limited field is far from 0 everywhere in the cube).
    """
    from spodify.encoder.basis import fit_spectral_basis, project

    basis = fit_spectral_basis(C[fit], progress=False)
    rest = np.setdiff1d(np.arange(len(C)), fit)
    alpha = project(C[rest], basis.basis)
    res = np.clip(sq[rest] - (alpha**2).sum(1), 0, None)  # ‖C − CVVᵀ‖² = ‖C‖² − ‖CV‖²
    per = np.sqrt(res / sq[rest])
    spread = float(((C[rest] - C.mean(axis=0)) ** 2).sum())
    return {"pooled": float(np.sqrt(res.sum() / sq[rest].sum())), "mean": float(per.mean()), "max": float(per.max()),
            "of_variation": float(np.sqrt(res.sum() / spread)), "rank": int(basis.singular_values.shape[0])}


def run_projection(args) -> None:
    from spodify.config import DataConfig, EncoderConfig
    from spodify.data.sources import list_sources
    from spodify.encoder.encode import store_for
    from spodify.pipeline.prepare import encode_sources
    from spodify.selection import chamfer_matrix, cluster_selection, surface_clouds

    cache = Path(args.cache).resolve()
    data = DataConfig(name="chairs", source="procedural", family="chairs", num_shapes=args.num_shapes, seed=0, validation_fraction=0.0, test_fraction=0.0)
    enc = EncoderConfig(resolution=args.resolution, workers=args.workers)
    sources = list_sources(data)
    store = store_for(enc, cache)
    t0 = time.perf_counter()
    rep = encode_sources(sources, store, workers=enc.workers, progress=True)
    t_enc = time.perf_counter() - t0
    ids = [s.id for s in sources if s.id in rep.keys]
    print(f"encoded {len(ids)} shapes at R={args.resolution} in {t_enc:.0f} s ({rep.computed} computed, {rep.reused} reused)", flush=True)
    keys = [rep.keys[i] for i in ids]
    by_id = {s.id: s for s in sources}
    t0 = time.perf_counter()
    sel_root = Path(store.root) / "selection"  # where data.select=cluster caches it, too
    D, cached = chamfer_matrix(
        lambda: surface_clouds(keys, lambda i: by_id[ids[i]].load(), 2048, cache_dir=sel_root / "clouds"),
        keys, cache_dir=sel_root / "chamfer", n_points=2048,
    )
    print(f"Chamfer matrix {D.shape} in {time.perf_counter() - t0:.0f} s (cached: {cached})", flush=True)
    # rows with NaN (the encoder's SDF on degenerate triangles) would make every error NaN: leave them out, loudly
    good = np.array([np.isfinite(np.asarray(store.load(k))).all() for k in keys])
    if not good.all():
        print(f"WARNING: {int((~good).sum())} store rows contain NaN and are left out: {[i for i, g in zip(ids, good) if not g]}", flush=True)
    first_bad = None if good.all() else int(np.argmin(good))
    keep = np.flatnonzero(good)
    ids = [ids[i] for i in keep]
    D = D[np.ix_(keep, keep)]
    X = store.matrix([keys[i] for i in keep])
    C = X.rows(0, X.shape[0]).astype(np.float64)
    sq = (C**2).sum(1)

    results = []
    methods = [f"cluster-{b}" for b in args.bandwidth] + ["random"]
    for n in args.n:
        for s in args.seeds:
            fits = {}
            for b in args.bandwidth:
                t0 = time.perf_counter()
                cl = cluster_selection(D, n, seed=s, epsilon=b if b in ("knn", "median") else float(b))
                fits[f"cluster-{b}"] = (cl.representatives, time.perf_counter() - t0, cl)
            fits["random"] = (np.sort(np.random.default_rng(s + 1).choice(len(ids), size=n, replace=False)), 0.0, None)
            for method in methods:
                fit, t_sel, cl = fits[method]
                r = projection_errors(C, sq, np.asarray(fit))
                r.update(n=n, seed=s, method=method, select_s=t_sel)
                if cl is not None:
                    r["epsilon"] = cl.dmap.epsilon
                    r["cluster_sizes_min_max"] = [int(cl.cluster_sizes.min()), int(cl.cluster_sizes.max())]
                results.append(r)
                print(json.dumps(r), flush=True)
    out = cache / f"selection-projection-R{args.resolution}-N{len(ids)}.csv"
    with open(out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["n", "seed", "method", "rank", "pooled", "mean", "max", "of_variation"], extrasaction="ignore")
        w.writeheader()
        w.writerows(results)
    print(f"\nper-run results: {out}")
    print(f"\n### Projection error of the {len(ids)} − n non-selected chairs, R={args.resolution}, basis at full rank n; "
          f"mean ± std over seeds {args.seeds}\n")
    print("| n | selection | pooled rel. L2 | mean per-shape rel. L2 | max per-shape rel. L2 | pooled / variation | beats random (pooled, same seed) |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    for n in args.n:
        by = {m: [r for r in results if r["n"] == n and r["method"] == m] for m in methods}
        for m in methods:
            cells = []
            for k in ("pooled", "mean", "max", "of_variation"):
                v = np.array([r[k] for r in by[m]])
                cells.append(f"{v.mean():.4f} ± {v.std(ddof=1) if len(v) > 1 else 0:.4f}")
            wins = "" if m == "random" else f"{sum(c['pooled'] < r['pooled'] for c, r in zip(by[m], by['random']))}/{len(by[m])}"
            print(f"| {n} | {m} | " + " | ".join(cells) + f" | {wins} |")
    if args.check_artifact:
        # prepare_artifact takes every encoded shape: check on the prefix before the first NaN row
        k = len(ids) if first_bad is None else first_bad
        n = min(args.n[0], k // 2)
        sub = DataConfig(**{**data.__dict__, "num_shapes": k})
        idx = np.arange(k)
        check_artifact(sub, enc, cache, C[idx], sq[idx], D[np.ix_(idx, idx)], n=n)


def check_artifact(data, enc, cache, C, sq, D, n) -> None:
    """prepare_artifact(select=cluster) must give the same fit set and rel_l2_heldout as
    the direct computation on the same shapes (data seed 0 = selection seed 0)."""
    from dataclasses import replace

    from spodify.encoder.artifact import SpectralArtifact
    from spodify.pipeline.prepare import prepare_artifact
    from spodify.selection import cluster_selection

    art = prepare_artifact(replace(data, select="cluster", select_n=n), enc, cache, progress=False)
    a = SpectralArtifact.load(art)
    reps = cluster_selection(D, n, seed=data.seed).representatives
    assert a.ids == [f"chairs_{i:05d}" for i in reps], "artifact's fit set differs from cluster_selection's"
    direct = projection_errors(C, sq, reps)
    with open(art / "reconstruction_error.csv") as fh:
        last = list(csv.DictReader(fh))[-1]
    print(f"\ncheck: artifact {art.name}: {len(a.ids)} fit ids, rel_l2_heldout(d={last['d']}) = {float(last['rel_l2_heldout']):.5f}, "
          f"direct pooled = {direct['pooled']:.5f}")
    assert abs(float(last["rel_l2_heldout"]) - direct["pooled"]) < 1e-4, "artifact and direct computation disagree"
    print("check: OK")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--timing", action="store_true")
    p.add_argument("--projection", action="store_true")
    p.add_argument("--sizes", type=int, nargs="+", default=[100, 200, 400])
    p.add_argument("--device", default="cpu")
    p.add_argument("--points", type=int, default=2048)
    p.add_argument("--threads", type=int, default=1, help="torch threads (2 collapse when anything else runs here)")
    p.add_argument("--num-shapes", type=int, default=300)
    p.add_argument("--resolution", type=int, default=64)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--n", type=int, nargs="+", default=[30, 60])
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    p.add_argument("--cache", default=str(ROOT / ".cache" / "bench-selection"))
    p.add_argument("--check-artifact", action="store_true")
    p.add_argument("--bandwidth", nargs="+", default=["knn", "median"], help="bandwidth rules to compare (knn, median, or numbers)")
    args = p.parse_args(argv)
    if not (args.timing or args.projection):
        p.error("choose --timing and/or --projection")
    _threads(args.threads)
    if args.timing:
        print_timing(run_timing(args.sizes, args.device, args.points), args.device)
    if args.projection:
        run_projection(args)


if __name__ == "__main__":
    sys.exit(main())
