"""Pairwise Chamfer engines on the same clouds, and the paper's whole evaluation protocol.

    python benchmarks/metrics.py [--samples 500] [--train 1000] [--pairs 40] [--threads 1 2]
                                 [--points 2048] [--emd-pairs 2] [--no-protocol | --protocol-only]
                                 [--protocol-threads 1 2] [--no-progress]

Clouds: ``2 * samples + train`` shapes (boxes, spheres, cylinders, capsules with random
proportions and rotations, unit-cube normalised), ``points`` each.

1. ms per pair on ``pairs x pairs`` sample-reference pairs, for every thread count, of
   * ``kdtree``: this project's exact engine (``pairwise_chamfer(engine="kdtree")``, index
     built once per cloud, its build time reported apart, per thread count);
   * ``cKDTree``: scipy's ``cKDTree`` built once per cloud, one ``query(k=1)`` per
     direction (``workers`` = threads);
   * ``torch``: the project's torch path on CPU (``engine="torch"``, batched
     ``baddbmm``-style expansion with min-reduction; ``torch.set_num_threads``) and
     ``torch.cdist`` per pair (squared, min both ways).
   Each with the process CPU time and the load average, so a loaded machine can be told
   from a slow engine.
2. Agreement of all of them with PointFlow's reference formulas (``distChamfer``:
   ``P = rx.t() + ry - 2 zz``, ``dl.mean(1) + dr.mean(1)``, here in float64) on the same
   pairs: max relative difference.
3. The paper's protocol (500 samples x 500 references + novelty against 1000 training
   shapes = 999 500 pairs, 2000 indexes) *extrapolated* from the kdtree rows: CPU ms per
   pair at one thread, wall ms per pair at each thread count. Labelled as such.
4. EMD (``--emd-pairs k``, 0 skips it): the auction (``pairwise_emd(method="auction")``,
   eps 1e-3 and 1e-4) and scipy's exact assignment on the first ``k`` sample-reference
   pairs, one thread: s per pair and the auction's excess over the exact value.
5. The protocol itself (unless ``--no-protocol``), at this run's sizes, once per
   ``--protocol-threads`` entry (default: the process's CPUs): ``generation_metrics``
   (1-NNA over the joint set: sample x reference, sample x sample, reference x reference;
   MMD, COV, JSD) and ``novelty`` against all ``train`` shapes, kdtree engine; wall time,
   CPU time, the load average before and after, and wall and CPU time scaled to the
   paper's 999 500 pairs (extrapolated unless ``--samples 500 --train 1000``; novelty is
   an exact nearest-neighbour search, whose cost per pair falls as the training set
   grows, so the scaling from a small run overestimates it).
   ``--protocol-only`` skips 1-4. (evaluate.py also runs novelty for the held-out
   references, another ``samples x train`` pairs, not counted here.)
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
import trimesh

from spodify.metrics import cloud_index, generation_metrics, meshes_to_pointclouds, novelty, pairwise_chamfer, pairwise_emd
from spodify.metrics.chamfer import default_threads


def shapes(n: int, seed: int) -> list[trimesh.Trimesh]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        kind = rng.integers(4)
        a, b, c = rng.uniform(0.2, 1.0, size=3)
        if kind == 0:
            m = trimesh.creation.box(extents=(a, b, c))
        elif kind == 1:
            m = trimesh.creation.icosphere(subdivisions=3).apply_scale((a, b, c))
        elif kind == 2:
            m = trimesh.creation.cylinder(radius=a / 2, height=b + 0.2, sections=48)
        else:
            m = trimesh.creation.capsule(radius=a / 3, height=b + 0.2)
        m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
        out.append(m)
    return out


def pointflow_cd(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """PointFlow's ``distChamfer`` + ``dl.mean(dim=1) + dr.mean(dim=1)`` for pairs
    ``x[k], y[k]`` (float64)."""
    a = torch.from_numpy(np.asarray(x, np.float64))
    b = torch.from_numpy(np.asarray(y, np.float64))
    xx, yy, zz = torch.bmm(a, a.transpose(2, 1)), torch.bmm(b, b.transpose(2, 1)), torch.bmm(a, b.transpose(2, 1))
    idx = torch.arange(a.shape[1])
    rx = xx[:, idx, idx].unsqueeze(1).expand_as(xx)
    ry = yy[:, idx, idx].unsqueeze(1).expand_as(yy)
    P = rx.transpose(2, 1) + ry - 2 * zz
    return (P.min(1)[0].mean(1) + P.min(2)[0].mean(1)).numpy()


def timed(fn):
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def ckdtree_matrix(X: np.ndarray, Y: np.ndarray, trees_x, trees_y, workers: int) -> np.ndarray:
    D = np.empty((len(X), len(Y)))
    for i in range(len(X)):
        for j in range(len(Y)):
            da, _ = trees_y[j].query(X[i], k=1, workers=workers)
            db, _ = trees_x[i].query(Y[j], k=1, workers=workers)
            D[i, j] = np.mean(da * da) + np.mean(db * db)
    return D


def cdist_matrix(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    tx, ty = torch.from_numpy(X), torch.from_numpy(Y)
    D = np.empty((len(X), len(Y)))
    with torch.inference_mode():
        for i in range(len(X)):
            for j in range(len(Y)):
                d = torch.cdist(tx[i], ty[j]).square_()
                D[i, j] = float(d.min(1)[0].double().mean() + d.min(0)[0].double().mean())
    return D


def load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


PAPER = (500, 1000)  # samples (= references), training shapes


def protocol_pairs(n: int, train: int) -> int:
    """Pairs of the protocol: N x N sample-reference, two N (N - 1) / 2 triangles, N x T."""
    return n * n + n * (n - 1) + n * train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=500, help="samples = references of the protocol")
    ap.add_argument("--train", type=int, default=1000, help="training shapes for novelty")
    ap.add_argument("--pairs", type=int, default=40, help="per-pair timings on pairs x pairs")
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="thread counts of the per-pair table")
    ap.add_argument("--emd-pairs", type=int, default=2, help="EMD timings on this many pairs (0: none)")
    ap.add_argument("--no-protocol", action="store_true", help="skip the protocol run")
    ap.add_argument("--protocol-only", action="store_true", help="only the protocol run (no per-pair table, no EMD)")
    ap.add_argument("--protocol-threads", type=int, nargs="+", default=None,
                    help="thread counts of the protocol run, one run each (default: the process's CPUs)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args()
    if args.no_protocol and args.protocol_only:
        ap.error("--no-protocol and --protocol-only exclude each other")
    from scipy.spatial import cKDTree

    n_all = 2 * args.samples + args.train
    pcs, dt, _ = timed(lambda: meshes_to_pointclouds(shapes(n_all, seed=0), n_points=args.points, seed=0,
                                                      progress=not args.no_progress))
    print(f"sampled {n_all} clouds of {args.points} points in {dt:.1f} s; {os.cpu_count()} CPUs, "
          f"default threads {default_threads()}, torch {torch.__version__}, load {load()}", flush=True)
    S, R, T = pcs[: args.samples], pcs[args.samples : 2 * args.samples], pcs[2 * args.samples :]
    cloud_index(S[:2])  # compile the kernels (cached on disk after the first run)
    pairwise_chamfer(cloud_index(S[:2]), cloud_index(R[:2]), progress=False)
    paper_pairs, paper_clouds = protocol_pairs(*PAPER), 2 * PAPER[0] + PAPER[1]  # the per-pair extrapolation
    kd_rows: dict[int, tuple[float, float]] = {}
    builds: dict[int, float] = {}
    if not args.protocol_only:
        k = min(args.pairs, args.samples)
        X, Y = S[:k], R[:k]
        pairs = k * k
        iy = cloud_index(Y)
        ref = np.stack([pointflow_cd(np.repeat(X[i : i + 1], k, axis=0), Y) for i in range(k)])  # one row at a time
        X64, Y64 = X.astype(np.float64), Y.astype(np.float64)
        trees_x = [cKDTree(p) for p in X64]
        trees_y = [cKDTree(p) for p in Y64]
        print(f"\nper pair, {k} x {k} = {pairs} sample-reference pairs, {args.points} points")
        head = (f"{'engine':>28} {'threads':>7} {'ms/pair':>8} {'CPU ms/pair':>11} {'max rel diff vs PointFlow':>26} "
                f"{'load 1/5/15':>14}")
        print(head + "\n" + "-" * len(head), flush=True)
        for threads in args.threads:
            torch.set_num_threads(threads)
            ix, t_ix, c_ix = timed(lambda: cloud_index(X, threads=threads))
            builds[threads] = t_ix / k
            print(f"{'kdtree index build, /cloud':>28} {threads:>7} {1e3 * t_ix / k:>8.3f} {1e3 * c_ix / k:>11.3f} "
                  f"{'':>26} {load():>14}", flush=True)
            rows = [
                ("kdtree (this engine)", lambda: pairwise_chamfer(ix, iy, threads=threads, progress=False)),
                ("scipy cKDTree (prebuilt)", lambda: ckdtree_matrix(X64, Y64, trees_x, trees_y, threads)),
                ("torch engine (batched bmm)", lambda: pairwise_chamfer(X, Y, engine="torch", device="cpu", progress=False)),
                ("torch.cdist per pair", lambda: cdist_matrix(X, Y)),
            ]
            for name, fn in rows:
                D, wall, cpu = timed(fn)
                rel = float(np.max(np.abs(D / ref - 1.0)))
                if name.startswith("kdtree"):
                    kd_rows[threads] = (wall / pairs, cpu / pairs)
                print(f"{name:>28} {threads:>7} {1e3 * wall / pairs:>8.3f} {1e3 * cpu / pairs:>11.3f} {rel:>26.1e} "
                      f"{load():>14}", flush=True)
        torch.set_num_threads(1)
        print(f"\nEXTRAPOLATED from the kdtree rows above (not measured): the paper's protocol, "
              f"{PAPER[0]} x {PAPER[0]} + novelty vs {PAPER[1]} = {paper_pairs} pairs, {paper_clouds} indexes, every "
              f"pair in full (an upper bound: novelty's exact search stops most of its pairs early)")
        if 1 in kd_rows:
            cpu1 = kd_rows[1][1] * paper_pairs + builds[1] * paper_clouds
            print(f"  one thread, CPU time per pair x pairs: {cpu1:.0f} s ({cpu1 / 60:.1f} min); on two uncontended "
                  f"cores at perfect scaling {cpu1 / 2:.0f} s ({cpu1 / 120:.1f} min)")
        for threads, (wall, _) in sorted(kd_rows.items()):
            tot = wall * paper_pairs + builds[threads] * paper_clouds
            print(f"  {threads} thread(s), wall time per pair x pairs (this run's load): {tot:.0f} s ({tot / 60:.1f} min)")
        if args.emd_pairs > 0:
            e = min(args.emd_pairs, k)
            pairwise_emd(X[:1, :64], Y[:1, :64], method="auction", progress=False)  # compile
            exact, t_ex, c_ex = timed(lambda: np.array([pairwise_emd(X[i : i + 1], Y[i : i + 1], progress=False)[0, 0]
                                                        for i in range(e)]))
            print(f"\nEMD, {e} pairs, {args.points} points, 1 thread")
            print(f"{'scipy linear_sum_assignment (exact)':>36}: {t_ex / e:.2f} s/pair wall, {c_ex / e:.2f} s CPU; load {load()}")
            for eps in (1e-3, 1e-4):
                got, t_a, c_a = timed(lambda: np.array([pairwise_emd(X[i : i + 1], Y[i : i + 1], method="auction", eps=eps,
                                                                     threads=1, progress=False)[0, 0] for i in range(e)]))
                print(f"{f'auction eps={eps:g}':>36}: {t_a / e:.2f} s/pair wall, {c_a / e:.2f} s CPU, above exact by "
                      f"{np.max(got / exact - 1):.1e} relative (bound eps / EMD = {eps / exact.min():.1e}); load {load()}",
                      flush=True)
    if args.no_protocol:
        return
    n = args.samples
    gen_pairs, nov_pairs = n * n + n * (n - 1), n * args.train
    paper_gen, paper_nov = PAPER[0] ** 2 + PAPER[0] * (PAPER[0] - 1), PAPER[0] * PAPER[1]
    measured = (n, args.train) == PAPER
    print(f"\nprotocol: {n} samples x {n} references (1-NNA, MMD, COV, JSD: {gen_pairs} pairs) + novelty against "
          f"{args.train} training shapes ({nov_pairs} pairs, exact nearest-neighbour search), {n_all} indexes, "
          f"kdtree engine", flush=True)
    head = (f"{'threads':>7} {'part':>10} {'wall s':>8} {'CPU s':>8} {'ms/pair wall':>12} {'ms/pair CPU':>11} "
            f"{'CPU/wall':>8} {'load before':>14} {'load after':>14} {'paper: wall min':>16} {'paper: CPU min':>15}")
    lines = []
    for threads in args.protocol_threads or [default_threads()]:
        before = load()
        t, c = time.perf_counter(), time.process_time()
        gm = generation_metrics(S, R, progress=not args.no_progress, threads=threads)
        w_gm, c_gm = time.perf_counter() - t, time.process_time() - c
        mid = load()
        t, c = time.perf_counter(), time.process_time()
        nov = novelty(S, T, progress=not args.no_progress, threads=threads) if args.train else None
        w_nv, c_nv = time.perf_counter() - t, time.process_time() - c
        parts = [("metrics", w_gm, c_gm, gen_pairs, paper_gen, before, mid)]
        if nov is not None:
            parts.append(("novelty", w_nv, c_nv, nov_pairs, paper_nov, mid, load()))
        tot_w = tot_c = 0.0
        for name, w, cp, pairs, paper, l0, l1 in parts:
            tot_w += w * paper / pairs
            tot_c += cp * paper / pairs
            lines.append(f"{threads:>7} {name:>10} {w:>8.1f} {cp:>8.1f} {1e3 * w / pairs:>12.3f} {1e3 * cp / pairs:>11.3f} "
                         f"{cp / w:>8.2f} {l0:>14} {l1:>14} {w * paper / pairs / 60:>16.1f} {cp * paper / pairs / 60:>15.1f}")
        lines.append(f"{threads:>7} {'total':>10} {w_gm + w_nv:>8.1f} {c_gm + c_nv:>8.1f} {'':>12} {'':>11} "
                     f"{(c_gm + c_nv) / (w_gm + w_nv):>8.2f} {before:>14} {load():>14} {tot_w / 60:>16.1f} {tot_c / 60:>15.1f}")
        print(f"  {threads} thread(s): MMD-CD x1e3 {gm['mmd_cd']:.3f}, COV {gm['cov_cd']:.1f} %, 1-NNA {gm['nna_cd']:.1f} %, "
              f"JSD {gm['jsd']:.4f}" + (f", novelty median {np.median(nov['distances']):.3e}" if nov is not None else ""),
              flush=True)
    print(head + "\n" + "-" * len(head) + "\n" + "\n".join(lines))
    print(f"(paper columns: each part's wall / CPU time x the paper's pairs of that part ({paper_gen} metrics, "
          f"{paper_nov} novelty) / this run's" + ("" if measured else ", i.e. EXTRAPOLATED") + "; index builds and JSD "
          "included. Novelty's cost per pair depends on the training set's size: scale from --train 1000. CPU min / "
          "threads is the wall time on that many uncontended cores at perfect scaling; CPU/wall well below the thread "
          "count means the process was waiting for a core)")

if __name__ == "__main__":
    main()
