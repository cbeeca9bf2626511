"""Decoding speed: spectral features → meshes, per object, by stage: this decoder, the one before
it, and the obvious PyWavelets baseline, in one run.

    python benchmarks/decode.py                                  # 32 procedural chairs at 256³, d = 512
    python benchmarks/decode.py --artifact <artifact dir> --d 256 --num 32
    python benchmarks/decode.py --resolution 128 --chairs 8 --batch 1 8

new (`spodify.encoder.decode.SpectralDecoder`): α V_dᵀ as one matmul per batch (numpy's BLAS
on a CPU) into a reused buffer; per object the zero-detail inverse DWT as banded GEMMs (`LowpassIDWT`) into a
reused field; marching cubes (scikit-image, Lewiner) on the box around the level only
(`surface_box`); the trimesh build with trimesh's vertex merge done on the colliding vertices
only (`mesh_from_marching_cubes`), all in one thread (the default). "new, overlapped"
(overlap=True): the inverse DWT and crop of the next object in a helper thread while marching
cubes runs — slower on our 2-core VM, so not the default.

existing: the decoder as it was before (commit 44ba4de): the same batched matmul, the
inverse DWT as transposed convolutions on the whole batch, marching cubes on the whole grid,
`trimesh.Trimesh(process=True)`. baseline: the obvious way, per shape: numpy α V_dᵀ,
PyWavelets `idwtn` of the low-pass block with zero details, the same whole-grid marching
cubes and trimesh build.

All three decode the same features in this run; seconds are wall time, the minimum over
--repeats; "per object" divides a batch's time by its size. The fields are compared (max |Δ|
against PyWavelets) and the meshing of one field (faces equal, max |Δ vertex|) before
anything is timed.

Without --artifact, K = --chairs procedural chairs are encoded at --resolution (in memory)
and their coefficient rows are orthonormalised into a basis V (m × K, QR), so α = C V
reconstructs them exactly (K ≤ d); V is padded to d columns with random columns whose α is 0,
so the matmul costs what it costs at d. V is built in the decoder's (d, m) layout, so the
benchmark holds one copy of it (4.3 GB at R = 256, d = 512).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def synthetic_problem(resolution: int, chairs: int, d: int, seed: int = 0):
    """(α (K, d) float32, V_dᵀ (d, m) float32 C-contiguous, settings, coeff_shape) from K encoded chairs."""
    from tqdm.auto import tqdm

    from spodify.config import EncoderConfig
    from spodify.data.procedural import generate_shape
    from spodify.encoder.encode import encode_mesh, encoder_settings
    from spodify.encoder.wavelet import lowpass_shape

    settings = encoder_settings(EncoderConfig(resolution=resolution))
    rows = [
        encode_mesh(generate_shape("chairs", i, seed), settings)[0]
        for i in tqdm(range(chairs), desc=f"encode {chairs} chairs at {resolution}³")
    ]
    C = np.stack(rows).astype(np.float64)  # (K, m)
    del rows
    m = C.shape[1]
    k = min(chairs, d)
    Q, _ = np.linalg.qr(C[:k].T)  # (m, k): the chairs' own orthonormal basis
    Vt = np.empty((d, m), dtype=np.float32)
    Vt[:k] = Q.T
    alpha = np.zeros((chairs, d), dtype=np.float32)
    alpha[:, :k] = (C @ Q).astype(np.float32)
    del C, Q
    rng = np.random.default_rng(seed)
    for r in range(k, d):  # padding rows with α = 0: they cost the matmul, change no field
        Vt[r] = rng.standard_normal(m, dtype=np.float32)
        Vt[r] *= 1.0 / np.sqrt(m)
    return alpha, Vt, settings, lowpass_shape(resolution, settings["wavelet"], settings["wavelet_mode"])


def artifact_problem(path: str, d: int, num: int):
    from spodify.encoder.artifact import SpectralArtifact

    art = SpectralArtifact.load(path)
    d = art.check_d(d)
    alpha = np.asarray(art.features[:num, :d], dtype=np.float32)
    Vt = np.ascontiguousarray(np.asarray(art.basis(d), dtype=np.float32).T)
    return alpha, Vt, art.meta["row_settings"], art.coeff_shape


def idwt_convt(coeffs, resolution: int, wavelet: str):
    """The existing decoder's inverse DWT (before LowpassIDWT): along each axis an upsampling
    convolution with the reconstruction low-pass filter (conv_transpose1d, stride 2), keeping
    samples L − 2 … L − 3 + R as PyWavelets' idwt does."""
    import pywt
    import torch
    import torch.nn.functional as F

    w = pywt.Wavelet(wavelet)
    filt = torch.as_tensor(w.rec_lo, dtype=coeffs.dtype).view(1, 1, -1)
    start = w.rec_len - 2
    x = coeffs
    for axis in (1, 2, 3):
        x = x.movedim(axis, -1)
        shape = x.shape
        y = F.conv_transpose1d(x.reshape(-1, 1, shape[-1]), filt, stride=2)[..., start : start + resolution]
        x = y.reshape(*shape[:-1], y.shape[-1]).movedim(-1, axis)
    return x


def mesh_whole_grid(field, level: float):
    """The existing decoder's field_to_mesh: marching cubes on the whole grid, process=True."""
    import trimesh
    from skimage.measure import marching_cubes

    field = np.asarray(field, dtype=np.float32)
    if not (field.min() < level < field.max()):
        return None
    R = field.shape[0]
    verts, faces, _, _ = marching_cubes(field, level=level, spacing=(1.0 / R,) * 3, gradient_direction="descent")
    return trimesh.Trimesh(vertices=verts + (0.5 / R - 0.5), faces=faces, process=True)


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
    ap.add_argument("--chairs", type=int, default=32)
    ap.add_argument("--d", type=int, default=512)
    ap.add_argument("--num", type=int, default=32, help="objects decoded per measurement (with --artifact)")
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: all CPUs)")
    ap.add_argument(
        "--skip-slow", action="store_true", help="end to end: the new path only (no existing / baseline rows)"
    )
    args = ap.parse_args()

    import pywt
    import torch
    import trimesh
    from skimage.measure import marching_cubes

    from spodify.encoder.decode import SpectralDecoder, field_to_mesh, mesh_from_marching_cubes, surface_box
    from spodify.encoder.limiter import surface_level
    from spodify.encoder.wavelet import LowpassIDWT, idwt_lowpass

    cpus = len(os.sched_getaffinity(0))
    torch.set_num_threads(args.threads or cpus)
    if args.artifact:
        alpha, Vt_np, settings, cshape = artifact_problem(args.artifact, args.d, args.num)
    else:
        alpha, Vt_np, settings, cshape = synthetic_problem(args.resolution, args.chairs, args.d)
    R, K, d = settings["resolution"], len(alpha), Vt_np.shape[0]
    level = surface_level(settings["limiter"])
    wav, mode = settings["wavelet"], settings["wavelet_mode"]
    print(
        f"# decode benchmark — {cpus} CPUs ({platform.processor() or platform.machine()}), torch threads {torch.get_num_threads()}, load average {os.getloadavg()[0]:.1f}"
    )
    print(
        f"# R = {R}, coefficients {cshape} (m = {Vt_np.shape[1]}), d = {d}, {K} objects, torch {torch.__version__}, PyWavelets {pywt.__version__}"
    )

    class _Art:  # the two attributes SpectralDecoder reads, without an artifact on disk
        meta = {"row_settings": settings}
        coeff_shape = tuple(cshape)

        @staticmethod
        def check_d(k):
            return k

        @staticmethod
        def basis(k):
            return Vt_np[:k].T  # (m, d) view: the decoder's (d, m) copy is then this very array

    dec = SpectralDecoder(_Art(), d)
    Vt = dec.Vt
    assert Vt.data_ptr() == Vt_np.ctypes.data, "the decoder copied V"

    def row(a):  # one object's coefficients, numpy
        return (a @ Vt_np).reshape(cshape)

    # correctness on these very features, before any timing
    n_check = min(2, K)
    f_pywt = np.stack([idwt_lowpass(row(alpha[i]), R, wav, mode) for i in range(n_check)])
    f_new = dec.fields(alpha[:n_check]).numpy()
    f_old = idwt_convt(torch.from_numpy(np.stack([row(alpha[i]) for i in range(n_check)])), R, wav).numpy()
    diff_new, diff_old = float(np.abs(f_new - f_pywt).max()), float(np.abs(f_old - f_pywt).max())
    # the meshing of one field: the new field_to_mesh against the existing one (faces must be equal)
    mesh_diff, same_faces = 0.0, 0
    for f in f_new:
        m_new, m_old = field_to_mesh(f, level), mesh_whole_grid(f, level)
        assert (m_new is None) == (m_old is None)
        if m_new is not None:
            assert np.array_equal(m_new.faces, m_old.faces), "the new meshing changed the mesh"
            mesh_diff = max(mesh_diff, float(np.abs(m_new.vertices - m_old.vertices).max()))
    # each path end to end from its own field (float32 fields that differ by round-off)
    for m_new, f in zip(dec.meshes(alpha[:n_check]), f_old):
        m_old = mesh_whole_grid(f, level)
        same_faces += m_new is not None and m_old is not None and np.array_equal(m_new.faces, m_old.faces)
    del f_old, f_new

    # per stage, one object, R³
    reps = args.repeats
    a1 = torch.from_numpy(alpha[:1])
    c1 = torch.from_numpy(row(alpha[0])[None].copy())
    field1 = f_pywt[0]
    box = surface_box(field1, level)
    verts, faces, _, _ = marching_cubes(field1, level=level, spacing=(1.0 / R,) * 3, gradient_direction="descent")
    verts = verts + (0.5 / R - 0.5)
    vb, fb, _, _ = marching_cubes(field1[box], level=level, spacing=(1.0 / R,) * 3, gradient_direction="descent")
    vb = vb + (np.array([b.start for b in box]) / R + 0.5 / R - 0.5)
    idwt = LowpassIDWT(R, wav, mode, reuse=True)
    out1 = torch.empty((1, R, R, R))
    B = min(max(args.batch), K)
    aB = torch.from_numpy(alpha[:B])
    cbuf = torch.empty((B, Vt.shape[1]))

    def mc(field, **kw):
        return marching_cubes(field, level=level, spacing=(1.0 / R,) * 3, gradient_direction="descent", **kw)

    t = {  # stage → seconds, one object
        "matmul numpy": best(lambda: alpha[:1] @ Vt_np, reps),
        "matmul torch": best(lambda: a1 @ Vt, reps),
        "matmul new": best(lambda: dec.coefficients(a1), reps),
        "matmul batch torch": best(lambda: aB @ Vt, reps) / B,
        "matmul batch new": best(lambda: dec.coefficients(aB, out=cbuf), reps) / B,
        "idwt pywt": best(lambda: idwt_lowpass(row(alpha[0]), R, wav, mode), reps),
        "idwt convt": best(lambda: idwt_convt(c1, R, wav), reps),
        "idwt new": best(lambda: idwt(c1, out=out1), reps),
        "box": best(lambda: surface_box(field1, level), reps),
        "mc grid": best(lambda: mc(field1), reps),
        "mc box": best(lambda: mc(field1[box]), reps),
        "mc box lorensen": best(lambda: mc(field1[box], method="lorensen"), reps),
        "trimesh process": best(lambda: trimesh.Trimesh(vertices=verts, faces=faces, process=True), reps),
        "trimesh new": best(lambda: mesh_from_marching_cubes(vb, fb), reps),
        "field to mesh old": best(lambda: mesh_whole_grid(field1, level), reps),
        "field to mesh new": best(lambda: field_to_mesh(field1, level), reps),
    }
    stages = [  # (stage, baseline, existing, new); None where a path has no such stage
        (
            "α V_dᵀ, 1 object (numpy / torch / decoder: numpy into a buffer)",
            t["matmul numpy"],
            t["matmul torch"],
            t["matmul new"],
        ),
        (
            f"α V_dᵀ per object in a batch of {B} (– / torch / decoder)",
            None,
            t["matmul batch torch"],
            t["matmul batch new"],
        ),
        ("inverse DWT (idwtn / conv_transpose1d / LowpassIDWT)", t["idwt pywt"], t["idwt convt"], t["idwt new"]),
        ("surface box (3 reductions)", None, None, t["box"]),
        ("marching cubes (whole grid / whole grid / box)", t["mc grid"], t["mc grid"], t["mc box"]),
        ("marching cubes on the box, method='lorensen' (not used: another mesh)", None, None, t["mc box lorensen"]),
        (
            "trimesh build (process=True / process=True / merge of collisions)",
            t["trimesh process"],
            t["trimesh process"],
            t["trimesh new"],
        ),
        (
            "field → mesh (field_to_mesh: the three rows above)",
            t["field to mesh old"],
            t["field to mesh old"],
            t["field to mesh new"],
        ),
    ]
    n_faces, box_frac = len(faces), float(np.prod([b.stop - b.start for b in box])) / field1.size
    del f_pywt

    def baseline(batch):
        return [mesh_whole_grid(idwt_lowpass(row(a), R, wav, mode), level) for a in batch]

    def existing(batch):
        C = torch.from_numpy(np.asarray(batch)) @ Vt
        fields = idwt_convt(C.view(-1, *cshape), R, wav).numpy()
        return [mesh_whole_grid(f, level) for f in fields]

    rows = []
    for B in args.batch:
        B = min(B, K)
        batch = alpha[:B]
        t_new = best(lambda: dec.meshes(batch, batch_size=B), reps) / B
        t_overlap = best(lambda: dec.meshes(batch, batch_size=B, overlap=True), reps) / B
        t_old = None if args.skip_slow else best(lambda: existing(batch), reps) / B
        t_base = None if args.skip_slow else best(lambda: baseline(batch), reps) / B
        rows.append((B, t_base, t_old, t_overlap, t_new))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    def f(x, digits=4):
        return "–" if x is None else f"{x:.{digits}f}"

    def ratio(x, y):
        return "–" if x is None or y is None else f"{x / y:.1f}×"

    print()
    print(f"| stage (one object, R = {R}) | baseline s | existing s | new s | existing / new |")
    print("|---|---|---|---|---|")
    for name, tb, to, tn in stages:
        print(f"| {name} | {f(tb)} | {f(to)} | {f(tn)} | {ratio(to, tn)} |")
    print(
        f"\nmarching cubes output: {n_faces} faces; surface box {box_frac:.2f} of the grid; max |field − PyWavelets| new {diff_new:.1e}, "
        f"existing {diff_old:.1e}; meshing one field: faces identical, max |Δ vertex| {mesh_diff:.1e}; "
        f"end to end, each from its own field: faces identical in {same_faces} of {n_check}"
    )
    print()
    print(
        "| batch | baseline s/object | existing s/object | new, overlapped s/object | new s/object | baseline / new | existing / new |"
    )
    print("|---|---|---|---|---|---|---|")
    for B, tb, to, ts, tn in rows:
        print(f"| {B} | {f(tb, 3)} | {f(to, 3)} | {f(ts, 3)} | {f(tn, 3)} | {ratio(tb, tn)} | {ratio(to, tn)} |")
    print(f"\npeak RSS {peak:.0f} MB (V_d: {Vt_np.nbytes / 2**20:.0f} MB float32, one copy)")


if __name__ == "__main__":
    main()
