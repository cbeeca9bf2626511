"""Full-rank reconstruction of real meshes through the spectral basis: the low-pass floor.

    python benchmarks/reconstruction.py [--resolution 64] [--meshes cow elephant fandisk]

Builds a basis from CGAL's meshes (Debian libcgal-demo; fetched like the tests do),
reconstructs each from all of its features, and prints Chamfer (PointFlow definition,
unit box) and volumetric IoU per mesh, for each limiter.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from spodify.config import DataConfig, EncoderConfig
from spodify.data.sources import list_sources
from spodify.encoder.artifact import SpectralArtifact
from spodify.pipeline.prepare import prepare_artifact
from spodify.pipeline.reconstruct import reconstruct_sources
from spodify.testing import cgal_cache_dir, cgal_tarball

CGAL_CACHE = cgal_cache_dir(Path(__file__).resolve().parents[1])


def cgal_dir() -> Path:
    out = CGAL_CACHE / "meshes"
    if not (out / "cow.off").exists():
        import tarfile

        tarball = cgal_tarball(CGAL_CACHE)
        if tarball is None:
            raise SystemExit("CGAL's data is unavailable: apt-get download libcgal-demo failed")
        out.mkdir(parents=True, exist_ok=True)
        with tarfile.open(tarball) as tar:
            for m in tar.getmembers():
                if m.isfile() and m.name.startswith("data/meshes/") and m.name.endswith(".off"):
                    m.name = Path(m.name).name
                    tar.extract(m, out, filter="data")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--meshes", nargs="+", default=["cow", "elephant", "fandisk"])
    ap.add_argument("--limiters", nargs="+", default=["tanh", "clip", "none"])
    args = ap.parse_args()
    src = cgal_dir()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "meshes"
        folder.mkdir()
        for name in args.meshes:
            os.symlink(src / f"{name}.off", folder / f"{name}.off")
        data = DataConfig(name="cgal", source="folder", root=str(folder), validation_fraction=0.0, test_fraction=0.0)
        print("| limiter | mesh | Chamfer (unit box) | IoU |\n|---|---|---|---|")
        for lim in args.limiters:
            t0 = time.perf_counter()
            enc = EncoderConfig(resolution=args.resolution, workers=2, limiter=lim)
            art = SpectralArtifact.load(prepare_artifact(data, enc, Path(tmp) / "cache", progress=False))
            rows = reconstruct_sources(list_sources(data), art, art.rank, Path(tmp) / "out", dict(zip(art.ids, art.features)), "fit", progress=False)
            for r in rows:
                print(f"| {lim} | {r['id']} | {r['chamfer']:.3g} | {r['iou']:.4f} |")
            print(f"| {lim} | **mean** | {np.mean([r['chamfer'] for r in rows]):.3g} | {np.mean([r['iou'] for r in rows]):.4f} |")
            print(f"<!-- {lim}: {time.perf_counter() - t0:.1f} s -->")


if __name__ == "__main__":
    main()
