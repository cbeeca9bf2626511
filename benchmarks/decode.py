"""Decoding speed: spectral features → meshes, per object, by stage, ours vs the obvious baseline.

    python benchmarks/decode.py                                  # 16 procedural chairs at 256³, d = 512
    python benchmarks/decode.py --artifact <artifact dir> --d 256 --num 32
    python benchmarks/decode.py --resolution 128 --chairs 8 --batch 1 8

Ours (`spodify.encoder.decode.SpectralDecoder`): α V_dᵀ as one torch matmul per batch, the
inverse DWT in torch (separable transposed convolutions, batched), marching cubes
(scikit-image) and the trimesh build per shape. Baseline: the same decoding written
the obvious way, per shape: numpy α V_dᵀ, PyWavelets `idwtn` of the low-pass block
with zero details, the same marching cubes. Both paths are timed in this run on the
same features; seconds are the minimum over --repeats; "per object" divides a batch's
time by its size. The torch and PyWavelets fields are compared (max |Δ|).

Without --artifact, K = --chairs procedural chairs are encoded at --resolution (in a
temporary store) and their coefficient rows are orthonormalised into a basis V (m × K,
QR), so α = C V reconstructs them exactly (K ≤ d); V is padded to d columns with
random columns whose α is 0, so the matmul costs what it costs at d.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def synthetic_problem(resolution: int, chairs: int, d: int, seed: int = 0):
    """(α (K, d) float32, V (m, d) float32, settings, coeff_shape) from K encoded chairs."""
    from tqdm.auto import tqdm

    from spodify.config import EncoderConfig
    from spodify.data.procedural import generate_shape
    from spodify.encoder.encode import encode_mesh, encoder_settings
    from spodify.encoder.wavelet import lowpass_shape

    settings = encoder_settings(EncoderConfig(resolution=resolution))
    rows = [encode_mesh(generate_shape("chairs", i, seed), settings)[0] for i in tqdm(range(chairs), desc=f"encode {chairs} chairs at {resolution}³")]
    C = np.stack(rows).astype(np.float64)  # (K, m)
    m = C.shape[1]
    k = min(chairs, d)
    Q, _ = np.linalg.qr(C[:k].T)  # (m, k): the chairs' own orthonormal basis
    V = np.empty((m, d), dtype=np.float32)
    V[:, :k] = Q
    if d > k:  # padding columns with α = 0: they cost the matmul, change no field
        V[:, k:] = np.random.default_rng(seed).standard_normal((m, d - k), dtype=np.float32) / np.sqrt(m)
    alpha = np.zeros((chairs, d), dtype=np.float32)
    alpha[:, :k] = (C @ Q).astype(np.float32)
    return alpha, V, settings, lowpass_shape(resolution, settings["wavelet"], settings["wavelet_mode"])


def artifact_problem(path: str, d: int, num: int):
    from spodify.encoder.artifact import SpectralArtifact

    art = SpectralArtifact.load(path)
    d = art.check_d(d)
    alpha = np.asarray(art.features[:num, :d], dtype=np.float32)
    V = np.require(art.basis(d), dtype=np.float32, requirements=["C"])
    return alpha, V, art.meta["row_settings"], art.coeff_shape


def best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--artifact", help="a spectral artifact directory (default: encode --chairs chairs)")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--chairs", type=int, default=16)
    ap.add_argument("--d", type=int, default=512)
    ap.add_argument("--num", type=int, default=16, help="objects decoded per measurement (with --artifact)")
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8, 16])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: all CPUs)")
    args = ap.parse_args()

    import pywt
    import torch
    import trimesh
    from skimage.measure import marching_cubes

    from spodify.encoder.decode import SpectralDecoder, field_to_mesh
    from spodify.encoder.limiter import surface_level
    from spodify.encoder.wavelet import idwt_lowpass, idwt_lowpass_torch

    cpus = len(os.sched_getaffinity(0))
    torch.set_num_threads(args.threads or cpus)
    if args.artifact:
        alpha, V, settings, cshape = artifact_problem(args.artifact, args.d, args.num)
    else:
        alpha, V, settings, cshape = synthetic_problem(args.resolution, args.chairs, args.d)
    R, K, d = settings["resolution"], len(alpha), V.shape[1]
    level = surface_level(settings["limiter"])
    wav, mode = settings["wavelet"], settings["wavelet_mode"]
    print(f"# decode benchmark — {cpus} CPUs, torch threads {torch.get_num_threads()}, load average {os.getloadavg()[0]:.1f}")
    print(f"# R = {R}, coefficients {cshape} (m = {V.shape[0]}), d = {d}, {K} objects, torch {torch.__version__}, PyWavelets {pywt.__version__}")

    # The decoder, as generate.py uses it (V_dᵀ held as a torch tensor).
    class _Art:  # the two attributes SpectralDecoder reads, without an artifact on disk
        meta = {"row_settings": settings}
        coeff_shape = tuple(cshape)

        @staticmethod
        def check_d(k):
            return k

        @staticmethod
        def basis(k):
            return V[:, :k]

    dec = SpectralDecoder(_Art(), d)
    Vt = dec.Vt  # (d, m), the decoder's own copy

    # correctness on these very features: torch field vs PyWavelets field
    f_torch = dec.fields(alpha[:2]).numpy()
    f_pywt = np.stack([idwt_lowpass((a @ V.T).reshape(cshape), R, wav, mode) for a in alpha[:2]])
    max_diff = float(np.abs(f_torch - f_pywt).max())

    # per stage, per object (one object at a time, and batched)
    a1 = torch.from_numpy(alpha[:1])
    field1 = f_torch[0]
    stage = {
        "α V_dᵀ (numpy, 1 object)": best(lambda: alpha[:1] @ V.T, args.repeats),
        "α V_dᵀ (torch, 1 object)": best(lambda: a1 @ Vt, args.repeats),
        "inverse DWT, PyWavelets idwtn": best(lambda: idwt_lowpass((alpha[0] @ V.T).reshape(cshape), R, wav, mode), args.repeats),
        "inverse DWT, torch": best(lambda: idwt_lowpass_torch(torch.from_numpy((alpha[0] @ V.T).reshape(1, *cshape)), R, wav, mode), args.repeats),
    }
    verts, faces, _, _ = marching_cubes(field1, level=level, spacing=(1.0 / R,) * 3, gradient_direction="descent")
    stage["marching cubes (skimage)"] = best(lambda: marching_cubes(field1, level=level, spacing=(1.0 / R,) * 3, gradient_direction="descent"), args.repeats)
    stage["trimesh build (merge, normals)"] = best(lambda: trimesh.Trimesh(vertices=verts, faces=faces, process=True), args.repeats)
    n_faces = len(faces)

    def baseline(batch):
        out = []
        for a in batch:
            out.append(field_to_mesh(idwt_lowpass((a @ V.T).reshape(cshape), R, wav, mode), level))
        return out

    rows = []
    for B in args.batch:
        B = min(B, K)
        batch = alpha[:B]
        t_ours = best(lambda: dec.meshes(batch, batch_size=B), args.repeats) / B
        t_base = best(lambda: baseline(batch), args.repeats) / B
        rows.append((B, t_ours, t_base))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    print()
    print(f"| stage (one object, R = {R}) | seconds |")
    print("|---|---|")
    for k, v in stage.items():
        print(f"| {k} | {v:.4f} |")
    print(f"\nmarching cubes output: {n_faces} faces; max |field torch − field PyWavelets| = {max_diff:.1e}")
    print()
    print("| batch | ours s/object | baseline s/object | baseline / ours |")
    print("|---|---|---|---|")
    for B, t_ours, t_base in rows:
        print(f"| {B} | {t_ours:.3f} | {t_base:.3f} | {t_base / t_ours:.2f}× |")
    print(f"\npeak RSS {peak:.0f} MB (V_d: {V.nbytes / 2**20:.0f} MB float32)")


if __name__ == "__main__":
    main()
