"""Encoder stages per mesh on one core, and the caps' winding number on open meshes (issue 24).

    python benchmarks/encode_open.py --stages --resolutions 64 128 256      # procedural chair 0
    python benchmarks/encode_open.py --open --resolutions 64 128            # CGAL meshes with holes, open shells
    python benchmarks/encode_open.py --table --resolutions 64 128 256       # the issue's table, pysdf beside ours

pysdf (a benchmark-only baseline, never a dependency of the project nor in requirements.lock):

    apt-get install libeigen3-dev
    CPATH=/usr/include/eigen3 .venv/bin/pip install pysdf==0.1.9

(without CPATH the build fails: pysdf's setup.py cannot parse Debian's Eigen 3.4 Macros.h, tries to
download Eigen, and compiles with `-INone`: "fatal error: Eigen/Core: No such file or directory").

Times are CPU seconds of this process (time.process_time; one thread: SPODIFY_SDF_THREADS=1,
OMP_NUM_THREADS=1), minimum over --repeats, after one call that compiles or loads the kernels;
on the shared 2-core machine CPU time is what carries over (wall time there is 2–5× more).

--stages: for the chair, the stages of `encode_mesh` — the unsigned distance, the inside test,
sign + limiter, the DWT low-pass — and the whole call, each (R, tree) in a fresh process;
--baseline DIR measures another source tree (main: `git archive main | tar -x -C DIR`) the same
way in the same run, back to back with this one:

    git archive main | tar -x -C /tmp/spodify-main
    python benchmarks/encode_open.py --stages --baseline /tmp/spodify-main --resolutions 64 128 256
--open: for CGAL's meshes with holes (elephant-with-holes, pig.stl, b9_mesh) and open shells made
from closed ones (--shell-holes faces removed at random: that many boundary loops), the inside
test (`inside_grid`) with each caps evaluator (--cap-methods: groups, tree, fwn; and auto, with what it
picked) — checking they agree cell by cell — and the unsigned distance. pysdf, where importable, in
the same run.

--fwn-error: for --holes at --resolutions, pcu's fast winding number against the exact winding number
(the crossing count minus every cap summed, at every cell): the error the "fwn" caps evaluator's margin
(`sdf._FWN_MARGIN`) must exceed, and how many cells fall within it.

    python benchmarks/encode_open.py --fwn-error --resolutions 64

--table: one markdown table, rows (mesh, R): faces, boundary loops (as the inside test sees them, after
its merge and orientation repair), and CPU s of our signed field (unsigned distance + inside test + the
sign: `unsigned_and_inside` and the compiled sign pass `encode_mesh` uses), the sign + limiter pass,
the DWT low-pass, the projection of one row at d = --d (512) — `basis.project` onto a *random* float32
m × d basis (N(0, 1/m) entries: orthonormal-ish columns), written to a temporary .npy and memory-mapped
as `_alpha_task` reads an artifact's basis.npy, m the real length of encode_mesh's row (c³) — the whole
`encode_mesh` (the real call; it does not project), encode_mesh followed by the projection in one timed
call (what `project_meshes` does per mesh), and pysdf on the same R³ cell centres (`pysdf.SDF(verts,
faces)` construction + the call, robust sign, n_threads=1), pysdf / ours, and the share of cells whose
sign pysdf agrees with. Settings: `encoder_settings(EncoderConfig(resolution=R))`. Meshes: procedural
chairs 0..--chairs−1 (the row is each column's median), CGAL's meshes with holes (--holes), open shells
(--shells, default fandisk.off, with --shell-holes random faces removed). Before each cell's timed calls
every function runs once on that mesh at min(R, --warmup-max) so numba's kernels are compiled or
loaded; a row is flagged if a kernel signature still appeared during its timed calls. Minimum over
--repeats (--big-repeats at R ≥ 256). A non-chair row predicted (8× its R/2 row's CPU s) above
--max-row-cpu is skipped and says so; --skip MESH@R skips rows by hand. Also printed: the projection
per row (one row, and a chunk as the encode workers project them) and the disk per shape at each R —
a fit row (m float32, `CoefficientStore.write`) and a projected row (store_projected=alpha: d_max =
encoder.max_rank float64, `write_alpha`), written to a temporary store and their file sizes measured.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def cpu(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t)
    return best, out


STAGES = ("unsigned distance", "inside", "sign + limiter", "DWT", "encode_mesh")


def stage_times(R: int, repeats: int) -> dict:
    """CPU s of each stage of encode_mesh for procedural chair 0 at R, with whichever spodify is
    importable (this tree, or --baseline's). The sign + limiter stage is what that tree's
    encode_mesh does: one compiled pass (`field_kernels.signed_limited`) where it exists, else
    np.negative(where=inside) (sdf_grid) then apply_limiter."""
    import spodify
    from spodify.data.procedural import generate_shape
    from spodify.encoder import sdf as S
    from spodify.encoder.encode import ENCODER_VERSION, encode_mesh
    from spodify.encoder.limiter import apply_limiter
    from spodify.encoder.normalize import normalization_transform
    from spodify.encoder.wavelet import dwt_lowpass

    m = generate_shape("chairs", 0, 0)
    v = normalization_transform(m.vertices, 0.05).apply(m.vertices)
    f = np.asarray(m.faces)
    settings = dict(
        resolution=R,
        pad=0.05,
        limiter="tanh",
        tanh_scale=1.0,
        clip_value=0.1,
        wavelet="coif1",
        wavelet_mode="symmetric",
    )
    settings["version"] = ENCODER_VERSION
    encode_mesh(m, dict(settings, resolution=16))  # compile or load the kernels
    encode_mesh(m, dict(settings, resolution=64))
    t_udf, dist = cpu(lambda: S.unsigned_distance_grid(v, f, R, workers=1), repeats)
    t_in, inside = cpu(lambda: S.inside_grid(v, f, R, workers=1), repeats)
    try:
        from spodify.encoder.field_kernels import signed_limited

        def sign_limit():
            out = dist.copy().reshape(-1)
            t = time.process_time()
            signed_limited(out, inside.reshape(-1), 0, 1.0, 0.1, out)
            return time.process_time() - t, out.reshape(dist.shape)
    except ImportError:

        def sign_limit():
            out = dist.copy()
            t = time.process_time()
            np.negative(out, out=out, where=inside)
            g = apply_limiter(out, "tanh", 1.0)
            return time.process_time() - t, g

    t_lim, g = min((sign_limit() for _ in range(repeats)), key=lambda r: r[0])
    t_dwt, _ = cpu(lambda: dwt_lowpass(g), repeats)
    t_enc, _ = cpu(lambda: encode_mesh(m, settings), repeats)
    return {
        "tree": str(Path(spodify.__file__).resolve().parents[2]),
        "version": ENCODER_VERSION,
        "unsigned distance": t_udf,
        "inside": t_in,
        "sign + limiter": t_lim,
        "DWT": t_dwt,
        "encode_mesh": t_enc,
    }


def stages(args) -> None:
    """The stage table, this tree against --baseline (a source tree: `git archive main | tar -x
    -C DIR`) in the same run: each (R, tree) in its own process, the two trees back to back."""
    import json
    import subprocess
    import sys

    trees = ([("baseline", Path(args.baseline).resolve())] if args.baseline else []) + [("this tree", ROOT)]
    print(f"\nchair 0 (procedural), CPU s of one thread, min of {args.repeats}")
    print("| R | tree | encoder version | " + " | ".join(f"{s} s" for s in STAGES) + " |")
    print("|---|---|---|" + "---|" * len(STAGES))
    for R in args.resolutions:
        rows = {}
        for name, tree in trees:
            env = dict(
                os.environ,
                PYTHONPATH=str(tree / "src"),
                SPODIFY_SDF_THREADS="1",
                OMP_NUM_THREADS="1",
                NUMBA_NUM_THREADS="1",
            )
            cmd = [sys.executable, __file__, "--stage-child", str(R), "--repeats", str(args.repeats)]
            out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
            r = rows[name] = json.loads(out.strip().splitlines()[-1])
            print(f"| {R} | {name} | {r['version']} | " + " | ".join(f"{r[s]:.3f}" for s in STAGES) + " |", flush=True)
        if len(rows) == 2:
            b, c = rows["baseline"], rows["this tree"]
            print(
                f"| {R} | baseline / this tree | | "
                + " | ".join(f"{b[s] / max(c[s], 1e-9):.1f}×" for s in STAGES)
                + " |",
                flush=True,
            )


def pysdf_time(v, f, R) -> str:
    try:
        import pysdf
    except ImportError:
        return "–"
    from spodify.encoder.sdf import grid_points

    pts = grid_points(R).astype(np.float32)
    t = time.process_time()
    pysdf.SDF(v.astype(np.float32), f.astype(np.uint32))(pts)
    return f"{time.process_time() - t:.3f}"


def open_meshes(args) -> None:
    import trimesh

    from spodify.encoder import sdf as S
    from spodify.encoder.normalize import normalization_transform

    meshes = _cgal_meshes()
    cases = []
    for name in args.holes:
        cases.append((name, None))
    for name in args.shells if args.shells is not None else ["fandisk.off", "elephant.off"]:
        cases.append((name, args.shell_holes))
    print(
        "\n| mesh | faces | loops | cap triangles | R | inside groups s | inside tree s | inside fwn s | inside auto s (picks) | same cells | unsigned distance s | pysdf s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, holes in cases:
        m = trimesh.load(meshes / name, process=False, force="mesh")
        v = normalization_transform(m.vertices, 0.05).apply(np.asarray(m.vertices, float))
        f = np.asarray(m.faces, np.int64)
        label = name
        if holes:
            keep = np.ones(len(f), bool)
            keep[np.random.default_rng(0).choice(len(f), holes, replace=False)] = False
            f, label = f[keep], f"{name} − {holes} faces"
        V, ff = S._merge(v, f)
        ff, _ = S.repair_orientation(V, ff)
        V2, _, ncap = S._close(V, ff)
        loops = len(V2) - len(V)
        for R in args.resolutions:
            t = {}
            got = {}
            for method in args.cap_methods + ["auto"]:
                S._CAPS_METHOD = method
                S.inside_grid(v, f, 16, workers=1)
                t[method], got[method] = cpu(lambda: S.inside_grid(v, f, R, workers=1), args.repeats)
            picks = S._CAP_STATS.get("method", "groups")  # what the last (auto) call took
            S._CAPS_METHOD = "auto"
            t = {k: f"{t[k]:.3f}" if k in t else "–" for k in ("groups", "tree", "fwn", "auto")}
            same = all(np.array_equal(got[k], got["auto"]) for k in got)
            t_udf, _ = cpu(lambda: S.unsigned_distance_grid(v, f, R, workers=1), 1)
            print(
                f"| {label} | {len(f)} | {loops} | {ncap} | {R} | {t['groups']} | {t['tree']} | {t['fwn']} | {t['auto']} ({picks}) | {same} | {t_udf:.3f} | {pysdf_time(v, f, R)} |",
                flush=True,
            )


# ----------------------------------------------------------------------------- --table (issue 24's encode table)


def _compiled_signatures() -> int:
    """How many numba signatures the encoder's kernel modules hold now (compiled or loaded from the
    cache): a timed call that raises this count compiled or loaded a kernel, and its time is not clean."""
    from numba.core.dispatcher import Dispatcher

    from spodify.encoder import field_kernels, sdf_kernels

    return sum(
        len(x.signatures)
        for mod in (sdf_kernels, field_kernels)
        for x in vars(mod).values()
        if isinstance(x, Dispatcher)
    )


def _table_meshes(args):
    """(label, trimesh, kind) of the table's meshes: procedural chairs, CGAL's meshes with holes, open shells."""
    import trimesh

    from spodify.data.procedural import generate_shape

    out = [(f"chair {i}", generate_shape("chairs", i), "chair") for i in range(args.chairs)]
    meshes = _cgal_meshes()
    for name in args.holes:
        out.append((name, trimesh.load(meshes / name, process=False, force="mesh"), "holes"))
    for name in args.shells if args.shells is not None else ["fandisk.off"]:
        m = trimesh.load(meshes / name, process=False, force="mesh")
        f = np.asarray(m.faces, np.int64)
        keep = np.ones(len(f), bool)
        keep[np.random.default_rng(0).choice(len(f), args.shell_holes, replace=False)] = False
        out.append(
            (
                f"{name} − {args.shell_holes} faces",
                trimesh.Trimesh(np.asarray(m.vertices), f[keep], process=False),
                "shell",
            )
        )
    return out


def _cgal_meshes() -> Path:
    """CGAL's data/meshes folder, extracted once into the test cache (spodify.testing)."""
    from spodify.testing import cgal_cache_dir, cgal_tarball

    cache = cgal_cache_dir(ROOT)
    meshes = cache / "meshes"
    if not meshes.is_dir():
        import tarfile

        with tarfile.open(cgal_tarball(cache)) as tar:
            tar.extractall(
                cache, members=[x for x in tar.getmembers() if x.name.startswith("data/meshes/")], filter="data"
            )
        (cache / "data" / "meshes").rename(meshes)
    return meshes


def _loops(v: np.ndarray, f: np.ndarray) -> int:
    """Boundary loops of the mesh as the inside test sees them (after its merge and orientation repair):
    `_close` adds one centroid vertex per loop."""
    from spodify.encoder import sdf as S

    V, ff = S._merge(v, f)
    ff, _ = S.repair_orientation(V, ff)
    V2, _, _ = S._close(V, ff)
    return len(V2) - len(V)


def _random_basis(path: Path, m: int, d: int, seed: int = 0) -> np.ndarray:
    """A float32 (m, d) .npy of N(0, 1/m) entries (columns of norm ≈ 1, inner products ≈ m^-½: orthonormal-ish),
    written in blocks and returned memory-mapped read-only, as `_alpha_task` reads an artifact's basis.npy."""
    rng = np.random.default_rng(seed)
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float32, shape=(m, d))
    for a in range(0, m, 1 << 16):
        b = min(m, a + (1 << 16))
        block = rng.standard_normal((b - a, d), dtype=np.float32)
        block *= np.float32(1.0 / np.sqrt(m))
        out[a:b] = block
    out.flush()
    del out
    return np.load(path, mmap_mode="r")


TABLE_COLS = ("sdf", "limiter", "dwt", "encode", "encode_alpha", "pysdf")


def table_cell(mesh, R: int, settings: dict, V: np.ndarray, repeats: int, warm_r: int, pysdf) -> dict:
    """CPU s of one (mesh, R): our signed field (unsigned distance + inside test + the sign, the compiled
    pass encode_mesh uses with the limiter "none"), the sign + tanh limiter pass, the DWT low-pass, the whole
    encode_mesh, encode_mesh followed by the projection onto V (what project_meshes does per mesh), pysdf
    on the same grid points. Every kernel is compiled or loaded first (every function once at
    min(R, warm_r) on this mesh); `compiled` counts signatures that appeared during the timed calls anyway."""
    from spodify.encoder import sdf as S
    from spodify.encoder.basis import project
    from spodify.encoder.encode import _KIND, encode_mesh
    from spodify.encoder.field_kernels import signed_limited
    from spodify.encoder.normalize import normalization_transform
    from spodify.encoder.sdf import grid_points
    from spodify.encoder.wavelet import dwt_lowpass

    transform = normalization_transform(mesh.vertices, settings["pad"])
    v = transform.apply(np.asarray(mesh.vertices, float))
    f = np.asarray(mesh.faces, np.int64)
    kind = _KIND[settings["limiter"]]

    def sdf(r):
        dist, inside = S.unsigned_and_inside(v, f, r, workers=1)
        flat = dist.reshape(-1)
        signed_limited(flat, inside.reshape(-1), 2, 1.0, 0.0, flat)  # kind 2: the sign alone
        return dist, inside

    def limiter(signed, inside):  # encode_mesh's one pass: sign + limiter, in place on the unsigned distance
        flat = np.abs(signed).reshape(-1)
        t = time.process_time()
        signed_limited(flat, inside.reshape(-1), kind, settings["tanh_scale"], settings["clip_value"], flat)
        return time.process_time() - t, flat.reshape(signed.shape)

    def dwt(g):
        return dwt_lowpass(g, settings["wavelet"], settings["wavelet_mode"])

    def encode(r):
        return encode_mesh(mesh, dict(settings, resolution=r))[0]

    # warm-up: every function once on this mesh (numba compiles or loads its kernels on the first call)
    rw = min(R, warm_r)
    s_w, in_w = sdf(rw)
    dwt(limiter(s_w, in_w)[1])
    encode(rw)
    before = _compiled_signatures()
    out = {}
    out["sdf"], (signed, inside) = cpu(lambda: sdf(R), repeats)
    out["limiter"], g = min((limiter(signed, inside) for _ in range(repeats)), key=lambda x: x[0])
    out["dwt"], coeffs = cpu(lambda: dwt(g), repeats)
    out["encode"], row = cpu(lambda: encode(R), repeats)
    out["encode_alpha"], _ = cpu(lambda: project(encode(R)[None], V), repeats)
    out["compiled"] = _compiled_signatures() - before
    out["m"] = int(row.size)
    assert row.size == coeffs.size == V.shape[0], (row.size, coeffs.size, V.shape)
    out["row"] = row
    if pysdf is not None:
        pts = grid_points(R).astype(np.float32)
        vf, ff = v.astype(np.float32), f.astype(np.uint32)

        def run_pysdf():  # construction (its KD-tree, robust raycast sign: the default) + the call, one thread
            return pysdf.SDF(vf, ff)(pts, n_threads=1)

        out["pysdf"], theirs = cpu(run_pysdf, repeats)
        out["agree"] = float(np.mean((theirs.reshape(inside.shape) > 0) == inside))  # pysdf: positive inside
        del pts, theirs
    return out


def projection_times(V: np.ndarray, repeats: int) -> dict:
    """CPU s of `project` (α = C V, float64 accumulation by column blocks) for one random row, and per row
    for a chunk of the size the encode workers project together (`prepare._alpha_chunks`: ≤ 64 rows, ≤ 256 MB)."""
    from spodify.encoder.basis import project

    m = V.shape[0]
    rng = np.random.default_rng(1)
    one = rng.standard_normal((1, m), dtype=np.float32)
    k = max(1, min(64, (256 << 20) // (4 * m)))
    chunk = rng.standard_normal((k, m), dtype=np.float32)
    project(one, V)  # warm-up: faults the basis into the page cache, loads BLAS
    t1, _ = cpu(lambda: project(one, V), repeats)
    tk, _ = cpu(lambda: project(chunk, V), repeats)
    return {"one": t1, "chunk": k, "per_row": tk / k}


def disk_row(R: int, row: np.ndarray, settings: dict, d_max: int) -> dict:
    """Bytes of one fit row (float32 (m,)) and one projected row (α, float64 (d_max,)), written by
    `CoefficientStore.write` / `write_alpha` into a temporary store: the .npy and .json files' sizes and
    what they occupy on disk (st_blocks)."""
    import tempfile

    from spodify.encoder.store import CoefficientStore

    with tempfile.TemporaryDirectory() as tmp:
        store = CoefficientStore(Path(tmp) / "store", dict(settings, resolution=R))
        key = store.key("bench")
        store.write(key, row, {"id": "bench", "transform": None, "seconds": 0.0})
        akey = store.alpha_key(key, "0" * 16)
        store.write_alpha(akey, np.random.default_rng(0).standard_normal(d_max), {"id": "bench", "sq_norm": 0.0})

        def usage(*paths):
            return sum(p.stat().st_size for p in paths), sum(p.stat().st_blocks * 512 for p in paths)

        fit_npy, fit_alloc = usage(store.row_path(key))
        fit_json, _ = usage(store.info_path(key))
        _, fit_all = usage(store.row_path(key), store.info_path(key))
        a_npy, _ = usage(store.alpha_path(akey))
        a_json, _ = usage(store.alpha_info_path(akey))
        _, a_all = usage(store.alpha_path(akey), store.alpha_info_path(akey))
    return {
        "m": row.size,
        "fit_npy": fit_npy,
        "fit_json": fit_json,
        "fit_alloc": fit_all,
        "a_npy": a_npy,
        "a_json": a_json,
        "a_alloc": a_all,
    }


def _bytes(b: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("KB", 1e3)):
        if b >= scale:
            return f"{b / scale:.3g} {unit}"
    return f"{b:.0f} B"


def encode_table(args) -> None:
    """The issue's table: rows (mesh, R), CPU s of each stage, the whole encode_mesh, pysdf beside it."""
    import signal
    import sys
    import tempfile

    from spodify.config import EncoderConfig
    from spodify.encoder.encode import ENCODER_VERSION, encoder_settings

    # a killed run (SIGTERM) still removes its temporary basis (4.5 GB at 256³): TemporaryDirectory's cleanup runs
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass
    try:
        import pysdf
    except ImportError:
        pysdf = None
        print("# pysdf not importable: its columns are empty (install: see the docstring)")
    meshes = _table_meshes(args)
    d_max = int(EncoderConfig().max_rank) if args.max_rank is None else args.max_rank
    skip = {tuple(s.rsplit("@", 1)) for s in args.skip}
    print(
        f"# encoder version {ENCODER_VERSION}; settings { {k: v for k, v in encoder_settings(EncoderConfig()).items() if k != 'resolution'} }; "
        f"projection d = {args.d}; pysdf {getattr(pysdf, '__version__', '0.1.9') if pysdf else 'absent'}"
    )
    results: dict[tuple[str, int], dict] = {}
    proj: dict[int, dict] = {}
    disk: dict[int, dict] = {}
    for R in args.resolutions:
        repeats = args.big_repeats if R >= 256 else args.repeats
        settings = encoder_settings(EncoderConfig(resolution=R))
        with tempfile.TemporaryDirectory(dir=args.tmp) as tmp:
            from spodify.encoder.wavelet import lowpass_shape

            m = int(np.prod(lowpass_shape(R, settings["wavelet"], settings["wavelet_mode"])))
            t0 = time.perf_counter()
            V = _random_basis(Path(tmp) / "basis.npy", m, args.d)
            print(
                f"# R = {R}: basis {m} × {args.d} float32 ({_bytes(4 * m * args.d)}) written in {time.perf_counter() - t0:.0f} s wall",
                file=sys.stderr,
                flush=True,
            )
            proj[R] = projection_times(V, repeats)
            for label, mesh, kind in meshes:
                base = label if kind != "chair" else "chair"
                prev = results.get((label, R // 2), {})
                predicted = 8 * prev["total"] * (repeats + 1) / (prev["repeats"] + 1) if "total" in prev else None
                if (base, str(R)) in skip or (label, str(R)) in skip:
                    results[(label, R)] = {"skipped": "--skip"}
                elif predicted is not None and args.max_row_cpu and predicted > args.max_row_cpu and kind != "chair":
                    results[(label, R)] = {
                        "skipped": f"predicted {predicted:.0f} CPU s (8× its {R // 2}³ row) > --max-row-cpu {args.max_row_cpu:.0f}"
                    }
                else:
                    t0, c0 = time.perf_counter(), time.process_time()
                    r = table_cell(mesh, R, settings, V, repeats, args.warmup_max, pysdf)
                    r["repeats"], r["total"] = repeats, time.process_time() - c0
                    r["wall"] = time.perf_counter() - t0
                    results[(label, R)] = r
                    if kind == "chair" and R not in disk:
                        disk[R] = disk_row(R, r["row"], settings, d_max)
                    r.pop("row")
                r = results[(label, R)]
                r["faces"], r["kind"] = len(mesh.faces), kind
                if "loops" not in r:
                    r["loops"] = _loops(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64))
                print(
                    f"# done {label} R={R}: "
                    + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()),
                    file=sys.stderr,
                    flush=True,
                )
            del V
    _print_table(args, meshes, results, proj, disk, d_max)


def _print_table(args, meshes, results, proj, disk, d_max) -> None:
    from statistics import median

    print(
        f"\nCPU s of one thread (time.process_time), min of --repeats {args.repeats} (R ≥ 256: {args.big_repeats}) after every "
        f"kernel was compiled or loaded; chairs: the median over {args.chairs} procedural chairs of each column"
    )
    print(
        f"| mesh | faces | boundary loops | R | our SDF s | limiter s | DWT s | projection s (d = {args.d}, 1 row) "
        "| encode_mesh s | encode_mesh + projection s | pysdf SDF s | pysdf / our SDF | pysdf / encode_mesh | signs = pysdf |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    labels = []
    if args.chairs:
        labels.append(("chair", [lab for lab, _, k in meshes if k == "chair"]))
    labels += [(lab, [lab]) for lab, _, k in meshes if k != "chair"]
    for name, group in labels:
        for R in args.resolutions:
            rs = [results[(lab, R)] for lab in group if (lab, R) in results]
            if not rs:
                continue

            def span(key):
                lo, hi = min(r[key] for r in rs), max(r[key] for r in rs)
                return f"{lo}" if lo == hi else f"{lo}–{hi}"

            faces, loops = span("faces"), span("loops")
            shown = f"procedural chair (median of {len(rs)})" if len(group) > 1 else name
            if "skipped" in rs[0]:
                print(f"| {shown} | {faces} | {loops} | {R} | skipped: {rs[0]['skipped']} |" + " |" * 9)
                continue

            def col(key, fmt="{:.3f}"):
                vals = [r[key] for r in rs if key in r]
                if not vals:
                    return "–"
                if fmt == "ratio":  # pysdf / ours: below 1, ours is the slower
                    x = median(vals)
                    return f"{x:.1f}×" if x >= 1 else f"{x:.3f}× (ours {1 / x:.1f}× slower)"
                return fmt.format(median(vals))

            for r in rs:
                if "pysdf" in r:
                    r["ratio"], r["ratio_enc"] = r["pysdf"] / r["sdf"], r["pysdf"] / r["encode"]
            flag = " ⚠ compiled during timing" if any(r["compiled"] for r in rs) else ""
            print(
                f"| {shown}{flag} | {faces} | {loops} | {R} | {col('sdf')} | {col('limiter', '{:.4f}')} | {col('dwt', '{:.4f}')} "
                f"| {proj[R]['one']:.3f} | {col('encode')} | {col('encode_alpha')} | {col('pysdf')} "
                f"| {col('ratio', 'ratio')} | {col('ratio_enc', 'ratio')} | {col('agree', '{:.4%}')} |"
            )
    print(
        "\nour SDF: unsigned distance + inside test + the sign (the compiled pass encode_mesh runs, limiter none); "
        "limiter: encode_mesh's sign + tanh pass on the unsigned distance; projection: `basis.project` of one row onto a "
        f"random float32 m × {args.d} basis memory-mapped from a .npy in the temp dir (page cache warm); "
        "encode_mesh + projection: the two in one timed call (what project_meshes does per mesh); "
        "pysdf: pysdf.SDF(verts, faces) (robust, the default) + the call on the R³ cell centres, n_threads=1."
    )
    print("\nProjection per row, CPU s (one row, and per row of a chunk as the encode workers project them)")
    print(f"| R | m | basis (m × {args.d} float32) | 1 row s | chunk rows | per row in the chunk s |")
    print("|---|---|---|---|---|---|")
    for R in args.resolutions:
        p = proj[R]
        m = next((r["m"] for (lab, rr), r in results.items() if rr == R and "m" in r), None)
        print(f"| {R} | {m:,} | {_bytes(4 * m * args.d)} | {p['one']:.3f} | {p['chunk']} | {p['per_row']:.4f} |")
    if disk:
        print(
            f"\nDisk per shape, written by CoefficientStore into a temporary store: a fit row (m float32, `write`) and a "
            f"projected row (store_projected=alpha: d_max = {d_max} float64, `write_alpha`); .npy bytes, the .json record, "
            "and both together as allocated on this filesystem (st_blocks)"
        )
        print(
            "| R | m | fit row .npy | fit row .json | fit row allocated | α row .npy | α row .json | α row allocated | fit / α (.npy) |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for R in args.resolutions:
            if R in disk:
                d = disk[R]
                print(
                    f"| {R} | {d['m']:,} | {_bytes(d['fit_npy'])} | {_bytes(d['fit_json'])} | {_bytes(d['fit_alloc'])} "
                    f"| {_bytes(d['a_npy'])} | {_bytes(d['a_json'])} | {_bytes(d['a_alloc'])} | {d['fit_npy'] / d['a_npy']:.0f}× |"
                )


def fwn_error(args) -> None:
    """--fwn-error: pcu's fast winding number against the exact one (n − w_C, w_C summed over every
    cap at every cell) on the whole R³ grid of each mesh with holes: the error behind `_FWN_MARGIN`."""
    import math

    import numba as nb
    import point_cloud_utils as pcu
    import trimesh

    from spodify.encoder import sdf as S
    from spodify.encoder.normalize import normalization_transform
    from spodify.encoder.sdf_kernels import _half_solid_angle

    @nb.njit(parallel=True)
    def caps_winding(tri, R):  # w_C at every cell centre, every cap triangle summed
        out = np.empty(R**3)
        for idx in nb.prange(R**3):
            px, py, pz = (idx // (R * R) + 0.5) / R - 0.5, ((idx // R) % R + 0.5) / R - 0.5, (idx % R + 0.5) / R - 0.5
            s = 0.0
            for t in range(tri.shape[0]):
                s += _half_solid_angle(tri, t, px, py, pz)
            out[idx] = s / (2.0 * math.pi)
        return out

    meshes = _cgal_meshes()
    print(
        f"\n| mesh | R | max \\|error\\| | 99.9th percentile | median | max where \\|w − ½\\| < 0.2 | cells within {S._FWN_MARGIN} of ½ | decisions pcu ≠ exact |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in args.holes:
        m = trimesh.load(meshes / name, process=False, force="mesh")
        v = normalization_transform(m.vertices, 0.05).apply(np.asarray(m.vertices, float))
        V, ff = S._merge(v, np.asarray(m.faces, np.int64))
        ff, _ = S.repair_orientation(V, ff)
        Vc, T, ncap = S._close(V, ff)
        for R in args.resolutions:
            n = S._crossing_count(Vc, T, R).reshape(-1)
            w = n - caps_winding(np.ascontiguousarray(Vc[T[len(T) - ncap :]].reshape(-1, 9)), R)
            fast = np.asarray(pcu.triangle_soup_fast_winding_number(V, ff, S.grid_points(R)))
            err, near = np.abs(fast - w), np.abs(w - 0.5)
            differ = int(((fast > 0.5) != (w > 0.5)).sum())
            print(
                f"| {name} | {R} | {err.max():.1e} | {np.quantile(err, 0.999):.1e} | {np.median(err):.1e} | "
                f"{err[near < 0.2].max() if (near < 0.2).any() else float('nan'):.1e} | {int((near < S._FWN_MARGIN).sum())} | {differ} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stages", action="store_true")
    ap.add_argument("--open", action="store_true")
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 128])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--holes", nargs="*", default=["elephant-with-holes.off", "pig.stl", "b9_mesh.off"])
    ap.add_argument(
        "--shells",
        nargs="*",
        default=None,
        help="closed CGAL meshes made open shells (default: fandisk.off elephant.off; --table: fandisk.off)",
    )
    ap.add_argument("--shell-holes", type=int, default=300)
    ap.add_argument(
        "--cap-methods",
        nargs="*",
        default=["groups", "tree", "fwn"],
        choices=["groups", "tree", "fwn"],
        help="--open: the cap evaluators timed beside auto (the groups and the tree take minutes on b9 at 128³)",
    )
    ap.add_argument(
        "--fwn-error",
        action="store_true",
        help="pcu's fast winding number against the exact one (--holes, --resolutions)",
    )
    ap.add_argument(
        "--table", action="store_true", help="the issue's encode table: stages, encode_mesh, pysdf; disk per shape"
    )
    ap.add_argument("--chairs", type=int, default=3, help="--table: procedural chairs 0..N-1 (their median is the row)")
    ap.add_argument("--d", type=int, default=512, help="--table: columns of the random basis the projection reads")
    ap.add_argument("--big-repeats", type=int, default=1, help="--table: --repeats at R ≥ 256")
    ap.add_argument(
        "--warmup-max",
        type=int,
        default=64,
        help="--table: each cell's warm-up runs every function once on its mesh at min(R, this)",
    )
    ap.add_argument(
        "--max-row-cpu",
        type=float,
        default=600.0,
        help="--table: skip a non-chair row predicted (8× its R/2 row's CPU s) above this; 0: never",
    )
    ap.add_argument(
        "--skip", nargs="*", default=[], metavar="MESH@R", help="--table: rows to skip, e.g. b9_mesh.off@256"
    )
    ap.add_argument(
        "--max-rank", type=int, default=None, help="--table: d_max of a projected row (default encoder.max_rank)"
    )
    ap.add_argument("--tmp", default=None, help="--table: folder for the temporary basis (4.5 GB at 256³, d = 512)")
    ap.add_argument(
        "--baseline", help="--stages: a source tree to measure in the same run (e.g. main, from git archive)"
    )
    ap.add_argument("--stage-child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.stage_child:
        import json

        print(json.dumps(stage_times(args.stage_child, args.repeats)))
        return
    os.environ.setdefault("SPODIFY_SDF_THREADS", "1")
    print(
        f"# {time.strftime('%Y-%m-%d %H:%M:%S %Z')}; {len(os.sched_getaffinity(0))} CPUs, load average "
        f"{os.getloadavg()[0]:.1f} at the start; CPU seconds, one thread"
    )
    if args.stages:
        stages(args)
    if args.open:
        open_meshes(args)
    if args.table:
        encode_table(args)
    if args.fwn_error:
        fwn_error(args)
    print(f"# load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
