"""Disk of the coefficient store per shape and for a data set: full rows vs α rows (issue 24).

    python benchmarks/store_disk.py                          # the table at R = 64, 128, 256 + a measured R = 64 store
    python benchmarks/store_disk.py --shapes 60 --fit 20 --measure-resolution 64 --workers 2

With encoder.store_projected=full every shape keeps its low-pass row (m = c³ float32); with alpha
(the default) only the n fit rows do, every other shape keeps α = C V (r = min(n, max_rank)
float64 numbers). Computed: the .npy files (128-byte header + the array) per shape at each R, and the
totals for --total shapes with --total-fit of them fitting the basis. Measured: one small procedural
store built in each mode at --measure-resolution (`prepare_artifact`, select=random), its files'
sizes (.npy arrays, .json records) and what they occupy on disk (st_blocks: a file takes whole
filesystem blocks, so a 1 KB record or a small α takes 4 KB on ext4).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

NPY_HEADER = 128
BLOCK = 4096  # ext4's block size


def fmt_bytes(b: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("KB", 1e3)):
        if b >= scale:
            return f"{b / scale:.3g} {unit}"
    return f"{b:.0f} B"


def computed(resolutions: list[int], total: int, n_fit: int, max_rank: int) -> None:
    from spodify.encoder.wavelet import lowpass_shape

    r = min(n_fit, max_rank)
    print(
        f"\nComputed: {total} shapes, n = {n_fit} fit rows, r = d_max = {r}; .npy files (128-byte header + array), and"
    )
    print(
        f"in brackets what they occupy on a {BLOCK // 1024} KB-block filesystem with each file's .json record (one block)"
    )
    print(
        "| R | c³ | fit row (m float32) | projected row, full | projected row, alpha (r float64) "
        f"| {total} shapes, full | {total} shapes, alpha | alpha / full |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for R in resolutions:
        c = lowpass_shape(R, "coif1", "symmetric")
        m = int(np.prod(c))
        row, alpha = NPY_HEADER + 4 * m, NPY_HEADER + 8 * r
        full_total, alpha_total = total * row, n_fit * row + (total - n_fit) * alpha
        full_alloc, alpha_alloc = total * allocated(row), n_fit * allocated(row) + (total - n_fit) * allocated(alpha)
        print(
            f"| {R} | {c[0]}³ = {m:,} | {fmt_bytes(row)} | {fmt_bytes(row)} | {fmt_bytes(alpha)} ({fmt_bytes(allocated(alpha))}) | "
            f"{fmt_bytes(full_total)} ({fmt_bytes(full_alloc)}) | {fmt_bytes(alpha_total)} ({fmt_bytes(alpha_alloc)}) | "
            f"{alpha_total / full_total:.3f} ({alpha_alloc / full_alloc:.3f}) |"
        )


def allocated(npy_bytes: int) -> int:
    """Bytes a .npy of this size and its .json record (< one block) occupy in whole filesystem blocks."""
    return -(-npy_bytes // BLOCK) * BLOCK + BLOCK


def _usage(root: Path) -> dict[str, dict[str, float]]:
    """Per folder (rows, alpha): files, apparent bytes of the .npy and .json, allocated bytes (st_blocks)."""
    out = {}
    for name in ("rows", "alpha"):
        npy = [p for p in (root / name).glob("*/*.npy") if not p.name.startswith(".")]
        js = [p for p in (root / name).glob("*/*.json") if not p.name.startswith(".")]
        out[name] = {
            "files": len(npy),
            "npy": sum(p.stat().st_size for p in npy),
            "json": sum(p.stat().st_size for p in js),
            "allocated": sum(p.stat().st_blocks * 512 for p in npy + js),
        }
    return out


def measured(R: int, shapes: int, n_fit: int, workers: int) -> None:
    from spodify.config import DataConfig, EncoderConfig
    from spodify.encoder.artifact import SpectralArtifact
    from spodify.pipeline.prepare import prepare_artifact

    data = DataConfig(name="chairs", family="chairs", num_shapes=shapes, select="random", select_n=n_fit)
    enc = EncoderConfig(resolution=R, workers=workers, pictures=False)
    print(
        f"\nMeasured: {shapes} procedural chairs at R = {R}, n = {n_fit} fit rows (select=random), "
        f"validation and test 10 % each, workers = {workers}"
    )
    print(
        "| mode | full rows | α rows | .npy bytes | .json bytes | allocated | per fit row (.npy) "
        "| per other row (.npy) | encode + SVD s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    per: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("full", "alpha"):
            t0 = time.perf_counter()
            art = SpectralArtifact.load(
                prepare_artifact(data, replace(enc, store_projected=mode), Path(tmp) / mode, progress=False)
            )
            seconds = time.perf_counter() - t0
            u = _usage(Path(art.meta["store"]))
            rows, alpha = u["rows"], u["alpha"]
            per_fit = rows["npy"] / max(1, rows["files"])
            per_other = alpha["npy"] / alpha["files"] if mode == "alpha" else per_fit
            per[mode] = {
                "fit": per_fit,
                "other": per_other,
                "rank": art.rank,
                "json": (rows["json"] + alpha["json"]) / (rows["files"] + alpha["files"]),
            }
            print(
                f"| {mode} | {rows['files']} | {alpha['files']} | {fmt_bytes(rows['npy'] + alpha['npy'])} | "
                f"{fmt_bytes(rows['json'] + alpha['json'])} | {fmt_bytes(rows['allocated'] + alpha['allocated'])} | "
                f"{fmt_bytes(per_fit)} | {fmt_bytes(per_other)} | {seconds:.1f} |"
            )
    rank = per["alpha"]["rank"]
    print(
        f"\nα row at r = {rank}: {NPY_HEADER} + 8·{rank} = {NPY_HEADER + 8 * rank} bytes (measured "
        f"{per['alpha']['other']:.0f}); each row or α also has a .json record of ~{per['alpha']['json']:.0f} bytes."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--total", type=int, default=10_000, help="shapes of the data set the totals are for")
    ap.add_argument("--total-fit", type=int, default=1000, help="of them, fit rows (n)")
    ap.add_argument("--max-rank", type=int, default=1000)
    ap.add_argument("--shapes", type=int, default=60, help="shapes of the measured store (0: no measurement)")
    ap.add_argument("--fit", type=int, default=20, help="fit rows of the measured store")
    ap.add_argument("--measure-resolution", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    computed(args.resolutions, args.total, args.total_fit, args.max_rank)
    if args.shapes:
        measured(args.measure_resolution, args.shapes, args.fit, args.workers)


if __name__ == "__main__":
    main()
