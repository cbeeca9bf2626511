"""Encoding and SVD throughput: Dask LocalCluster with 1 vs 2 workers, beside the local path.

    python benchmarks/scaling.py                                   # 24 chairs at R = 64, best of 2
    python benchmarks/scaling.py --meshes 48 --workers 1 2 4       # more meshes, more workers
    python benchmarks/scaling.py --resolution 256 --meshes 4 --workers 1 --no-local   # s/mesh at the paper's R

Each configuration encodes the same procedural chairs into a fresh store (nothing
cached), so the time is SDF + limiter + DWT + the atomic row write, plus the backend's
overhead. Dask clusters are started and warmed (every worker imports the encoder and
encodes one small mesh) before the clock starts: cluster start-up (~5 s) is reported
separately. The SVD row fits the basis of the encoded rows on the same cluster.
Wall-clock seconds on a shared machine, so each configuration is run --repeats times
(fresh store each time) and the fastest is reported, with the load average; "task s"
is the mean wall time inside one task (load, SDF, DWT, write) of that fastest repeat,
and "CPU s/mesh" the CPU time all encoding processes spent per mesh (the client, the
pool's children or the Dask workers): on a loaded machine wall time grows, CPU time
much less, so meshes/s on an idle machine ≈ workers / CPU s/mesh.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("OMP_NUM_THREADS", "1")


def _warm() -> int:
    """Run on every worker: import the encoder and encode one small mesh."""
    from spodify.config import EncoderConfig
    from spodify.data.sources import procedural_sources
    from spodify.encoder.encode import encode_mesh, encoder_settings

    encode_mesh(procedural_sources("chairs", 1, 99)[0].load(), encoder_settings(EncoderConfig(resolution=16)))
    return os.getpid()


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process and of its waited-for children."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _worker_cpu(client) -> float:
    return sum(client.run(_cpu_seconds).values()) if client is not None else 0.0


def _load() -> str:
    return " / ".join(f"{x:.2f}" for x in os.getloadavg())


def run(meshes: int, resolution: int, workers: list[int], local: bool, seed: int, repeats: int = 2) -> list[dict]:
    import distributed

    from spodify.config import EncoderConfig
    from spodify.data.sources import procedural_sources
    from spodify.encoder.basis import fit_spectral_basis
    from spodify.encoder.encode import store_for
    from spodify.pipeline.dask_backend import fit_spectral_basis_dask
    from spodify.pipeline.prepare import encode_sources

    sources = procedural_sources("chairs", meshes, seed)
    enc = EncoderConfig(resolution=resolution)
    rows: list[dict] = []
    tmp = Path(tempfile.mkdtemp(prefix="spodify-scaling-"))
    try:
        configs: list[tuple[str, int]] = ([("local", 0), ("local", 2)] if local else []) + [("dask", w) for w in workers]
        for i, (backend, w) in enumerate(configs):
            row = {"backend": backend, "workers": w, "meshes": meshes, "R": resolution, "load_before": _load()}
            cluster = client = None
            if backend == "dask":
                t0 = time.perf_counter()
                cluster = distributed.LocalCluster(n_workers=w, threads_per_worker=1, processes=True,
                                                   dashboard_address=None, env={"OMP_NUM_THREADS": "1"})
                client = distributed.Client(cluster)
                client.run(_warm)
                row["startup_s"] = time.perf_counter() - t0
            best = None
            for rep in range(repeats):
                store = store_for(enc, tmp / f"{backend}{w}-{rep}")
                c0, t0 = _cpu_seconds() + _worker_cpu(client), time.perf_counter()
                report = encode_sources(sources, store, workers=w, progress=False, client=client)
                seconds = time.perf_counter() - t0
                cpu = _cpu_seconds() + _worker_cpu(client) - c0
                if report.failures or report.computed != meshes:
                    raise RuntimeError(f"{backend}/{w}: {report.computed} of {meshes} encoded; failures {report.failures[:3]}")
                if best is None or seconds < best[0]:
                    best = (seconds, store, report, cpu)
            row["encode_s"], store, report, row["cpu_s"] = best
            row["cpu_s"] /= meshes
            row["task_s"] = sum(store.info(k)["seconds"] for k in report.keys.values()) / meshes
            keys = list(report.keys.values())
            t0 = time.perf_counter()
            if client is not None:
                fit_spectral_basis_dask(client, store, keys, basis_out=tmp / f"V{i}.npy", progress=False)
            else:
                X = store.matrix(keys)
                fit_spectral_basis(X.columns, n=X.shape[0], m=X.shape[1], basis_out=tmp / f"V{i}.npy", progress=False)
            row["svd_s"] = time.perf_counter() - t0
            row["load_after"] = _load()
            if client is not None:
                client.close()
                cluster.close()
            rows.append(row)
            print(f"  {backend:5s} workers={w}: {row['encode_s']:.1f} s encode, {row['svd_s']:.2f} s SVD", file=sys.stderr)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


def table(rows: list[dict]) -> str:
    base = next((r["encode_s"] for r in rows if r["backend"] == "dask" and r["workers"] == 1), None)
    out = ["| backend | workers | meshes | R | encode s | meshes/s | wall s/mesh | task s | CPU s/mesh | vs 1 Dask worker | SVD s | cluster start s | load before → after |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rate = r["meshes"] / r["encode_s"]
        speed = f"×{base / r['encode_s']:.2f}" if base else "—"
        start = f"{r['startup_s']:.1f}" if "startup_s" in r else "—"
        label = "local (this process)" if r["backend"] == "local" and r["workers"] == 0 else r["backend"]
        out.append(f"| {label} | {r['workers'] or '—'} | {r['meshes']} | {r['R']} | {r['encode_s']:.1f} | {rate:.2f} | "
                   f"{r['encode_s'] / r['meshes']:.2f} | {r['task_s']:.2f} | {r['cpu_s']:.2f} | {speed} | {r['svd_s']:.2f} | {start} | {r['load_before']} → {r['load_after']} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--meshes", type=int, default=24)
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--no-local", action="store_true", help="skip the local-path rows (this process; 2 processes)")
    ap.add_argument("--seed", type=int, default=7, help="procedural seed of the chairs")
    ap.add_argument("--repeats", type=int, default=2, help="runs per configuration (the fastest is reported)")
    args = ap.parse_args()
    import dask
    import numpy

    print(f"machine: {platform.machine()} {os.cpu_count()} CPUs, {platform.platform()}; python {platform.python_version()}, "
          f"numpy {numpy.__version__}, dask {dask.__version__}; OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
    print(f"command: python benchmarks/scaling.py {' '.join(sys.argv[1:])}".rstrip())
    rows = run(args.meshes, args.resolution, args.workers, not args.no_local, args.seed, args.repeats)
    print(table(rows))


if __name__ == "__main__":
    main()
