"""What the representation itself keeps of a chair: the low-pass floor per limiter scale k and R.

For each (R, k): encode N embedded chairs (SDF → ½ tanh(k f) − ½ → one-level coif1 low-pass),
decode each one's own coefficients (inverse DWT with zero details → marching cubes at the
surface level; no SVD, i.e. the full-rank floor any generator on this representation sits on)
and report, beside the field's statistics:

  single %      decoded shapes with exactly one connected component (the source chairs: 100 %)
  floaters %    decoded shapes with a component under 1 % of the area
  CD ×10³       PointFlow Chamfer between decoded and source surface (2048 points, unit cube)
  g sat. %      grid share where the limiter saturates (|g + ½| > 0.45): what "far field → 0/−1" buys
  g range       1st–99th percentile of g over the grid (k = 1 is nearly affine: about [−0.7, −0.3])

    python benchmarks/representation.py --shapes 60 --k 1 4 8 16 --resolutions 64

With --truncations, also the oracle through the SVD basis of the default artifact (1000 chairs,
64³): 100 random training chairs decoded from their first d features, for each d given:

    python benchmarks/representation.py --shapes 0 --truncations 128 256 512 900
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from spodify.config import EncoderConfig
from spodify.data.procedural import generate_shape
from spodify.encoder.decode import decode_coefficients
from spodify.encoder.encode import encoder_settings, limited_field
from spodify.encoder.wavelet import dwt_lowpass
from spodify.metrics import chamfer_distance, mesh_components, normalize_unit_cube, sample_surface


def measure(R: int, k: float, n: int) -> dict:
    settings = encoder_settings(EncoderConfig(resolution=R, tanh_scale=k))
    single, floaters, cds, sat, lo, hi = [], [], [], [], [], []
    t0 = time.perf_counter()
    for i in range(n):
        mesh = generate_shape("chairs", i)
        field, transform = limited_field(mesh, settings)
        sat.append(float((np.abs(field + 0.5) > 0.45).mean()))
        lo.append(float(np.percentile(field, 1)))
        hi.append(float(np.percentile(field, 99)))
        coeffs = dwt_lowpass(field, settings["wavelet"], settings["wavelet_mode"])
        decoded = decode_coefficients(coeffs[None], settings, coeffs.shape)[0]
        if decoded is None or len(decoded.faces) == 0:
            single.append(False), floaters.append(True), cds.append(np.nan)
            continue
        comp = mesh_components(decoded)
        single.append(comp["n_components"] == 1)
        floaters.append(comp["n_floaters"] > 0)
        src = transform.apply(mesh.vertices)
        a = normalize_unit_cube(sample_surface(decoded, 2048, seed=i)[None])[0]
        b = normalize_unit_cube(sample_surface(type(mesh)(vertices=src, faces=mesh.faces, process=False), 2048, seed=10_000 + i)[None])[0]
        cds.append(chamfer_distance(a, b))
    return {"R": R, "k": k, "n": n, "single": 100 * np.mean(single), "floaters": 100 * np.mean(floaters),
            "cd": 1e3 * np.nanmean(cds), "sat": 100 * np.mean(sat), "g_lo": np.mean(lo), "g_hi": np.mean(hi),
            "s_per_shape": (time.perf_counter() - t0) / n}


def truncation_table(ds: list[int], n: int = 100, seed: int = 0) -> None:
    """Single-component and floater shares of n training chairs decoded from d features."""
    from spodify.config import DataConfig
    from spodify.encoder.artifact import SpectralArtifact
    from spodify.encoder.decode import decode_features
    from spodify.metrics import mesh_quality
    from spodify.pipeline.prepare import prepare_artifact

    art = SpectralArtifact.load(prepare_artifact(DataConfig(), EncoderConfig(), ".cache"))
    rows = np.random.default_rng(seed).choice(len(art.features), n, replace=False)
    print("| d | single component % | with floaters % |\n|---|---|---|")
    for d in ds:
        q = mesh_quality(decode_features(art.features[rows, : art.check_d(d)], art, progress=False))
        print(f"| {d} | {q['single_component']:.0f} | {q['with_floaters']:.0f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shapes", type=int, default=60)
    ap.add_argument("--k", type=float, nargs="+", default=[1.0, 4.0, 8.0, 16.0])
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64])
    ap.add_argument("--truncations", type=int, nargs="*", default=[])
    args = ap.parse_args()
    if args.truncations:
        truncation_table(args.truncations)
    if not args.shapes:
        return
    print("| R | k | shapes | single % | floaters % | CD ×10³ | g sat. % | g range (1–99 %) | s/shape |")
    print("|---|---|---|---|---|---|---|---|---|")
    for R in args.resolutions:
        for k in args.k:
            r = measure(R, k, args.shapes)
            print(f"| {R} | {k:g} | {r['n']} | {r['single']:.0f} | {r['floaters']:.0f} | {r['cd']:.3f} | {r['sat']:.1f} | "
                  f"[{r['g_lo']:.2f}, {r['g_hi']:.2f}] | {r['s_per_shape']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
