"""Same-run A/B of Chamfer kernel versions: CPU time per pair on the same prebuilt indexes.

    git show 206c58d:src/spodify/metrics/nn_kernels.py > /tmp/nn_before.py
    python benchmarks/chamfer_kernel_ab.py /tmp/nn_before.py src/spodify/metrics/nn_kernels.py \
        [--pairs 24] [--reps 9] [--points 2048]

Each argument is a copy of ``spodify/metrics/nn_kernels.py`` (any version with
``leaf_starts``, ``build_index`` and ``chamfer_pairs(apts, anode, asrt, bpts, bnode, bsrt,
ii, jj, out)``). Clouds: the first ``2 * pairs`` shapes of ``benchmarks/metrics.py``
(seed 0); ``pairs x pairs`` pairs, one thread. The versions run interleaved, ``reps``
rounds, so a machine shared with other jobs slows all of them alike; the minimum and
the median of the process CPU time per pair are printed with the load average, and
each version's CD matrix is compared with the first's (bit for bit, or the largest
relative difference).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from spodify.metrics import meshes_to_pointclouds


def _shapes(n: int, seed: int) -> list:
    """benchmarks/metrics.py's clouds (its ``shapes``), loaded by path."""
    spec = importlib.util.spec_from_file_location("benchmark_metrics", Path(__file__).resolve().with_name("metrics.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.shapes(n, seed)


def load_kernels(path: str, k: int, tmp: str):
    """A copy of the file under a name of its own in a fresh folder, so that numba's disk
    cache (kept beside the file, keyed by module) is neither read from nor written to the
    project's: each version compiles once per run."""
    copy = Path(tmp) / f"nn_kernels_ab{k}.py"
    shutil.copyfile(path, copy)
    spec = importlib.util.spec_from_file_location(copy.stem, copy)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[copy.stem] = mod  # numba's cache pickles refer to the module by name
    spec.loader.exec_module(mod)
    return mod


def index(nk, X: np.ndarray) -> tuple:
    starts = nk.leaf_starts(X.shape[1], nk.S)
    L = len(starts) - 1
    pts = np.empty((X.shape[0], 3, nk.S * L), X.dtype)
    nodes = np.empty((X.shape[0], 6, 2 * L), X.dtype)
    nk.build_index(X, starts, pts, nodes)
    return pts, nodes, starts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("kernels", nargs="+", help="paths of nn_kernels.py versions")
    ap.add_argument("--pairs", type=int, default=24)
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument("--points", type=int, default=2048)
    args = ap.parse_args()
    k = args.pairs
    pcs = meshes_to_pointclouds(_shapes(2 * k, seed=0), n_points=args.points, seed=0, progress=False)
    X, Y = pcs[:k], pcs[k:]
    ii, jj = (a.ravel().astype(np.int64) for a in np.meshgrid(np.arange(k), np.arange(k), indexing="ij"))
    runs = []
    tmp = tempfile.mkdtemp(prefix="chamfer_ab_")
    for n, path in enumerate(args.kernels):
        nk = load_kernels(path, n, tmp)
        a, b = index(nk, X), index(nk, Y)
        nk.chamfer_pairs(*a, *b, ii[:2], jj[:2], np.empty(2))  # compile (or load the cache)
        c = time.process_time()
        index(nk, X)
        runs.append(dict(path=path, nk=nk, a=a, b=b, cpu=[], build=(time.process_time() - c) / k))
    ref = None
    for _ in range(args.reps):
        for r in runs:
            out = np.empty(len(ii))
            c = time.process_time()
            r["evals"] = r["nk"].chamfer_pairs(*r["a"], *r["b"], ii, jj, out)
            r["cpu"].append(time.process_time() - c)
            ref = out if ref is None else ref
            r["same"] = "bit-identical" if np.array_equal(out, ref) else f"max rel diff {np.max(np.abs(out / ref - 1)):.1e}"
    n = len(ii)
    print(f"{k} x {k} = {n} pairs, {args.points} points, 1 thread, {args.reps} interleaved rounds; "
          f"load {'/'.join(f'{v:.2f}' for v in os.getloadavg())}")
    for r in runs:
        print(f"{r['path']}: CPU ms/pair min {1e3 * min(r['cpu']) / n:.3f} median {1e3 * np.median(r['cpu']) / n:.3f}; "
              f"distances/pair {r['evals'] / n:.0f}; build {1e3 * r['build']:.2f} ms/cloud CPU; vs first: {r['same']}")


if __name__ == "__main__":
    main()
