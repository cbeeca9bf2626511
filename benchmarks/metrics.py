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

``--default-protocol`` (nothing else runs): the project's default evaluation on procedural
chairs (:func:`chair_sets`, cached as an .npz under ``--cache``): for each of three
generators (``model``: held-out chairs, jittered; ``oracle``: training chairs resampled;
``gaussian``: random blobs) ``generation_metrics`` by its four bounded nearest-neighbour
searches against ``--protocol-samples`` references (R -> R computed once, then read back
from a resume folder), and novelty of the three sample sets and the references against all
``--train`` training chairs. Table: per part the pairs, pairs computed / pruned, distances,
wall and CPU s; ``--target-samples 1000`` adds CPU s extrapolated to that set size (label
in the output). The previous engine (full matrices; novelty without the bound) runs on
``--old-subsample`` clouds in the same run, extrapolated and labelled so::

    python benchmarks/metrics.py --default-protocol --protocol-samples 1000 --train 8000
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
import trimesh

from spodify.metrics import (
    cloud_index,
    generation_metrics,
    meshes_to_pointclouds,
    novelty,
    pairwise_chamfer,
    pairwise_emd,
)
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
    ap.add_argument("--default-protocol", action="store_true",
                    help="only the default protocol on procedural chairs: --protocol-samples per set, --train shapes")
    ap.add_argument("--protocol-samples", type=int, default=1000, help="--default-protocol: samples = references")
    ap.add_argument("--old-subsample", type=int, default=16,
                    help="--default-protocol: the previous engine on this many clouds, extrapolated (0: skip)")
    ap.add_argument("--cache", default=".cache/benchmarks", help="--default-protocol: where the chair clouds are kept")
    ap.add_argument("--target-samples", type=int, default=0,
                    help="--default-protocol: also scale CPU times to this many samples (0: protocol-samples)")
    args = ap.parse_args()
    if args.default_protocol:
        return default_protocol(args)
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


# --------------------------------------------------------------------------- #
# --default-protocol: the project's default evaluation at realistic scale
# --------------------------------------------------------------------------- #
def _chair(item: tuple[int, int, int]) -> np.ndarray:
    from spodify.data.procedural import generate_shape
    from spodify.metrics import sample_surface

    index, seed, points = item
    return sample_surface(generate_shape("chairs", index), points, seed=seed)


def chair_sets(n: int, train: int, points: int, cache: str, progress: bool) -> dict[str, np.ndarray]:
    """The default protocol's clouds, from procedural chairs (unit-cube frame), cached in
    ``cache`` (an .npz per size) for reruns:

    * ``train``: chairs ``0 .. train-1``; ``refs``: chairs ``train .. train+n-1`` (held out);
    * ``model``: chairs ``train+n .. train+2n-1`` (a held-out batch), each point jittered by
      N(0, 0.005^2): a generator close to the data but copying nothing;
    * ``oracle``: training chairs ``0 .. n-1`` sampled again (other surface points) and
      jittered by N(0, 0.002^2): near-copies of training shapes;
    * ``gaussian``: smooth random blobs, N(0, Sigma) points with a random rotation and axis
      scales in [0.08, 0.25]: far from every shape, partly outside the cube.
    """
    from concurrent.futures import ProcessPoolExecutor
    from pathlib import Path

    from tqdm.auto import tqdm

    path = Path(cache) / f"chairs-n{n}-t{train}-p{points}.npz"
    if path.exists():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    items = ([(i, i, points) for i in range(train + 2 * n)]
             + [(i, 10**6 + i, points) for i in range(n)])  # the oracle's resampled training chairs
    with ProcessPoolExecutor(max_workers=default_threads()) as pool:
        clouds = np.stack(list(tqdm(pool.map(_chair, items, chunksize=16), total=len(items), disable=not progress,
                                    desc="chairs")))
    rng = np.random.default_rng(0)
    out = {"train": clouds[:train], "refs": clouds[train : train + n]}
    out["model"] = (clouds[train + n : train + 2 * n] + rng.normal(0, 0.005, (n, points, 3))).astype(np.float32)
    out["oracle"] = (clouds[train + 2 * n :] + rng.normal(0, 0.002, (n, points, 3))).astype(np.float32)
    blobs = np.empty((n, points, 3), np.float32)
    for k in range(n):
        rot = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        blobs[k] = (rng.normal(0, 1, (points, 3)) * rng.uniform(0.08, 0.25, 3)) @ rot.T
    out["gaussian"] = blobs
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **out)
    return out


def default_protocol(args: argparse.Namespace) -> None:
    """Three generators x (1-NNA, MMD, COV by the four bounded searches) + novelty of the
    three sample sets and the references against all training shapes; the previous
    engine (full matrices, novelty without the bound) on a subsample, extrapolated."""
    import tempfile

    from spodify.metrics.chamfer import cloud_grid, nearest_chamfer

    n, t_n, threads = args.protocol_samples, args.train, default_threads()
    target = args.target_samples or n  # the "x" column: times scaled to target samples (= references)
    (sets, dt, _) = timed(lambda: chair_sets(max(n, target), t_n, args.points, args.cache, not args.no_progress))
    sets = {k: v if k == "train" else v[:n] for k, v in sets.items()}  # a subsample of the target-size sets
    print(f"{n} samples x 3 generators, {n} references, {t_n} training chairs, {args.points} points "
          f"(clouds ready in {dt:.1f} s, cache {args.cache}); threads {threads}, load {load()}", flush=True)
    cloud_index(sets["refs"][:2])
    nearest_chamfer(sets["refs"][:3], sets["refs"][:3], exclude_self=True, progress=False)  # compile / load
    pr = not args.no_progress
    rows = []
    (idx, w, c) = timed(lambda: {k: cloud_index(v, threads) for k, v in sets.items()})
    (_, w2, c2) = timed(lambda: [cloud_grid(v, threads=threads) for v in idx.values()])
    rows.append(("indexes + grids, all sets", "", "", "", "", w + w2, c + c2, (2 * target + t_n) / (2 * n + t_n)))
    resume = tempfile.mkdtemp(prefix="nnb-resume-")  # the R -> R search is computed once and reused
    totals = {}
    for gen in ("model", "oracle", "gaussian"):
        (gm, w, c) = timed(lambda: generation_metrics(sets[gen], sets["refs"], progress=pr, threads=threads,
                                                      resume_dir=resume, return_stats=True))
        print(f"  {gen}: MMD-CD x1e3 {gm['mmd_cd']:.3f}, COV {gm['cov_cd']:.1f} %, 1-NNA {gm['nna_cd']:.2f} % "
              f"(ref {gm['nna_cd_acc_ref']:.1f}, sample {gm['nna_cd_acc_sample']:.1f}), load {load()}", flush=True)
        for part, st in gm["cd_search"].items():
            note = " (read back)" if st["resumed"] else ""
            rows.append((f"{gen} {part}{note}", st["candidates"], st["computed"] if not st["resumed"] else 0,
                         st["pruned"] / st["candidates"], st["distances"] if not st["resumed"] else 0, st["seconds"], None,
                         None))
        rows.append((f"{gen} metrics total (incl. JSD)", "", "", "", "", w, c, (target / n) ** 2))
        totals[gen] = (w, c)
    for name in ("model", "oracle", "gaussian", "refs"):
        (res, w, c) = timed(lambda: nearest_chamfer(idx[name], idx["train"], threads=threads, progress=pr,
                                                    return_stats=True, desc=f"novelty {name}"))
        st = res[2]
        print(f"  novelty {name}: median {np.median(res[0]):.3e}, load {load()}", flush=True)
        rows.append((f"novelty {name} -> train", st.candidates, st.computed, st.pruned_share, st.distances, w, c,
                     target / n))
        totals[f"novelty {name}"] = (w, c)
    # the previous engine on a subsample, extrapolated
    k = args.old_subsample
    old = []
    if k:
        sub = slice(0, k)
        (_, w, c) = timed(lambda: pairwise_chamfer(idx["model"][sub], idx["refs"][sub], threads=threads, progress=False))
        per_pair = (w / (k * k), c / (k * k))
        mat_pairs = target * target + target * (target - 1)
        old.append((f"matrices, one generator ({k}x{k} S x R measured)", mat_pairs, per_pair))
        for name in ("model", "gaussian"):
            (res, w, c) = timed(lambda: nearest_chamfer(idx[name][sub], idx["train"], threads=threads, progress=False,
                                                        bound=False, return_stats=True))
            old.append((f"novelty {name}, no bound ({k} queries measured)", target * t_n, (w / (k * t_n), c / (k * t_n))))
    head = (f"{'part':>44} {'pairs':>10} {'computed':>10} {'pruned %':>8} {'distances':>14} {'wall s':>8} {'CPU s':>8} "
            f"{f'CPU s x{target}':>12}")
    print("\n" + head + "\n" + "-" * len(head))
    for name, pairs, comp, pr_, dist, w, c, sc in rows:
        print(f"{name:>44} {pairs!s:>10} {comp!s:>10} {('' if pr_ == '' else f'{100 * pr_:.2f}'):>8} {dist!s:>14} "
              f"{w:>8.1f} {'' if c is None else f'{c:.1f}':>8} {'' if sc is None else f'{c * sc:.0f}':>12}")
    tw = sum(r[5] for r in rows if r[6] is not None)
    tc = sum(r[6] for r in rows if r[6] is not None)
    tx = sum(r[6] * r[7] for r in rows if r[6] is not None)
    print(f"{'TOTAL (measured, this load)':>44} {'':>10} {'':>10} {'':>8} {'':>14} {tw:>8.1f} {tc:>8.1f} {tx:>12.0f}"
          f"   load {load()}")
    if target != n:
        print(f"(CPU s x{target}: EXTRAPOLATED to {target} samples = references per generator: metrics by (target / n)^2 "
              f"pairs, an upper bound as the pruned share grows with the set; novelty by target / n queries, same "
              f"{t_n} candidates; on 2 quiet cores the wall time is about CPU / 2)")
    if old:
        print(f"\nprevious engine, EXTRAPOLATED from a subsample (same run) to {target} samples:")
        tot_w = tot_c = 0.0
        for name, pairs, (pw, pc) in old:
            mult = 3 if name.startswith("matrices") else 1
            print(f"  {name}: {1e3 * pw:.4f} ms/pair wall, {1e3 * pc:.4f} CPU -> {pairs} pairs: {pw * pairs:.0f} s wall, "
                  f"{pc * pairs:.0f} s CPU" + (" (x3 generators)" if mult == 3 else ""))
        mw, mc = old[0][2]
        nw = np.mean([o[2][0] for o in old[1:]]) if len(old) > 1 else 0.0
        nc = np.mean([o[2][1] for o in old[1:]]) if len(old) > 1 else 0.0
        tot_w = 3 * mw * mat_pairs + 4 * nw * target * t_n
        tot_c = 3 * mc * mat_pairs + 4 * nc * target * t_n
        print(f"  whole protocol at {target} samples, previous engine (3 x matrices + 4 x novelty at the mean of the "
              f"rows above): "
              f"{tot_w / 60:.0f} min wall, {tot_c / 60:.0f} min CPU")


if __name__ == "__main__":
    main()
