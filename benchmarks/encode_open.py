"""Encoder stages per mesh on one core, and the caps' winding number on open meshes (issue 24).

    python benchmarks/encode_open.py --stages --resolutions 64 128 256      # procedural chair 0
    python benchmarks/encode_open.py --open --resolutions 64 128            # CGAL meshes with holes, open shells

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
test (`inside_grid`) with each caps evaluator (groups, tree, auto) — checking they agree cell by
cell — and the unsigned distance. pysdf, where importable, in the same run.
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
    cases = []
    for name in args.holes:
        cases.append((name, None))
    for name in args.shells:
        cases.append((name, args.shell_holes))
    print(
        "\n| mesh | faces | loops | cap triangles | R | inside groups s | inside tree s | inside auto s (picks) | same cells | unsigned distance s | pysdf s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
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
            for method in ("groups", "tree", "auto"):
                S._CAPS_METHOD = method
                S.inside_grid(v, f, 16, workers=1)
                t[method], got[method] = cpu(lambda: S.inside_grid(v, f, R, workers=1), args.repeats)
            S._CAPS_METHOD = "auto"
            picks = "tree" if ncap >= S._CAP_TREE_MIN_PER_LOOP * max(loops, 1) else "groups"
            same = all(np.array_equal(got[k], got["groups"]) for k in got)
            t_udf, _ = cpu(lambda: S.unsigned_distance_grid(v, f, R, workers=1), 1)
            print(
                f"| {label} | {len(f)} | {loops} | {ncap} | {R} | {t['groups']:.3f} | {t['tree']:.3f} | {t['auto']:.3f} ({picks}) | {same} | {t_udf:.3f} | {pysdf_time(v, f, R)} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stages", action="store_true")
    ap.add_argument("--open", action="store_true")
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 128])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--holes", nargs="*", default=["elephant-with-holes.off", "pig.stl", "b9_mesh.off"])
    ap.add_argument("--shells", nargs="*", default=["fandisk.off", "elephant.off"])
    ap.add_argument("--shell-holes", type=int, default=300)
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
        f"# {len(os.sched_getaffinity(0))} CPUs, load average {os.getloadavg()[0]:.1f} at the start; CPU seconds, one thread"
    )
    if args.stages:
        stages(args)
    if args.open:
        open_meshes(args)
    print(f"# load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
