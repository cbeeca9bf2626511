"""Encoder speed per mesh: SDF (ours fast, ours exact = pcu, pysdf), DWT low-pass (ours, PyWavelets), store write.

    python benchmarks/encode.py                          # R = 64, 128, 256 × fandisk_large, chair
    python benchmarks/encode.py --resolutions 64 128     # fewer sizes
    python benchmarks/encode.py --exact-max 128          # skip the slow exact path above 128
    python benchmarks/encode.py --svd                    # also: spectral basis fit, n=1000, m=34³
    python benchmarks/encode.py --svd-only --svd-m 130   # m=130³ (writes a 8.8 GB matrix to the temp dir)

Every measurement runs in a fresh subprocess, so its peak memory (ru_maxrss, in MB)
is its own; "base" is that process' RSS after imports and loading the mesh, before the
measured call. Seconds are the minimum over --repeats runs (other work on a shared
machine only ever adds time). pysdf is an optional baseline (`CPATH=/usr/include/eigen3
pip install pysdf`, Debian libeigen3-dev); it is never a dependency. The accuracy
columns compare the fast field with the exact one (pcu closest points, recomputed by
brute force where the two disagree by more than 1e-6 in the band): max |error| within
2 voxels of the surface, max |error| elsewhere in voxels (1/R), and the number of
voxels whose sign differs (exact: pcu's fast winding number > ½; fast: the exact
generalised winding number > ½, so a few voxels right at a hole's ½ level may differ).

Meshes: CGAL's fandisk_large.off (Debian libcgal-dev's data.tar.gz, or `apt-get download
libcgal-demo`; extracted to --cache) and procedural chair 0 (seed 0), both normalised
into [-0.45, 0.45]³ (pad 0.05).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CGAL_TARBALL = Path("/usr/share/doc/libcgal-dev/data.tar.gz")


def rss_mb() -> float:
    """Peak RSS of this process in MB: VmHWM (reset at exec; ru_maxrss can report the
    forking parent's peak instead)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def current_rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


# ----------------------------------------------------------------------------- meshes


def cgal_fandisk(cache: Path) -> Path:
    """fandisk_large.off from CGAL's data set, extracted once into `cache`."""
    return cgal_mesh("fandisk_large", cache)


def cgal_mesh(name: str, cache: Path) -> Path:
    """data/meshes/<name>.off from CGAL's data set, extracted once into `cache`."""
    out = cache / f"{name}.off"
    if out.exists():
        return out
    cache.mkdir(parents=True, exist_ok=True)
    tarball = CGAL_TARBALL
    if not tarball.exists():
        tarball = cache / "pkg" / "usr/share/doc/libcgal-dev/data.tar.gz"
        if not tarball.exists():
            with tempfile.TemporaryDirectory() as tmp:
                try:
                    subprocess.run(["apt-get", "download", "libcgal-demo"], cwd=tmp, check=True, capture_output=True, timeout=600)
                except (subprocess.SubprocessError, OSError):
                    subprocess.run(["apt-get", "update", "-qq"], check=True, capture_output=True, timeout=600)
                    subprocess.run(["apt-get", "download", "libcgal-demo"], cwd=tmp, check=True, capture_output=True, timeout=600)
                deb = next(Path(tmp).glob("libcgal-demo*.deb"))
                subprocess.run(["dpkg", "-x", str(deb), str(cache / "pkg")], check=True)
            if not tarball.exists():  # the demo package ships the same data tarball
                found = list((cache / "pkg").rglob("data.tar.gz"))
                if not found:
                    raise FileNotFoundError("no CGAL data.tar.gz in libcgal-demo")
                tarball = found[0]
    with tarfile.open(tarball) as tar:
        member = tar.getmember(f"data/meshes/{name}.off")
        member.name = out.name
        tar.extract(member, cache, filter="data")
    return out


def load_mesh(name: str, cache: Path):
    """Normalised (vertices, faces); cached as .npz so that workers do not pay (or count
    the memory of) mesh generation."""
    import numpy as np

    npz = cache / f"{name.replace('/', '-').replace(':', '-')}-normalised.npz"
    if npz.exists():
        d = np.load(npz)
        return d["v"], d["f"]
    v, f = _make_mesh(name, cache)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(npz, v=v, f=f)
    return v, f


def _make_mesh(name: str, cache: Path):
    import numpy as np
    import trimesh

    from spodify.encoder.normalize import normalization_transform

    if "/" in name:  # a damaged CGAL mesh, "<cgal name>/<case>" (spodify.data.wild)
        return _wild(name, cache).vertices_normalised
    if name == "fandisk_large":
        m = trimesh.load(cgal_fandisk(cache), process=False, force="mesh")
    elif name.startswith("cgal:"):
        m = trimesh.load(cgal_mesh(name[5:], cache), process=False, force="mesh")
    elif name == "chair":
        from spodify.data.procedural import generate_shape

        m = generate_shape("chairs", 0, 0)
    else:
        raise ValueError(f"unknown mesh {name!r}")
    t = normalization_transform(m.vertices, 0.05)
    return np.ascontiguousarray(t.apply(m.vertices)), np.ascontiguousarray(np.asarray(m.faces, dtype=np.int64))


def _wild(name: str, cache: Path):
    """The damaged mesh "<cgal name>/<case>", normalised, with its true inside at any R
    (the union of the clean solids' insides, same normalisation)."""
    import numpy as np
    import trimesh

    from spodify.data.wild import make_wild
    from spodify.encoder.normalize import normalization_transform

    base, case = name.split("/")
    m = trimesh.load(cgal_mesh(base, cache), process=False, force="mesh")
    w = make_wild(case, np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64))
    t = normalization_transform(w.vertices, 0.05)
    w.vertices_normalised = (np.ascontiguousarray(t.apply(w.vertices)), w.faces)
    w.transform = t
    return w


def wild_truth(name: str, R: int, cache: Path):
    """(R, R, R) bool: the inside of the clean original(s) of a damaged mesh."""
    import numpy as np

    from spodify.encoder.sdf import inside_grid

    w = _wild(name, cache)
    truth = np.zeros((R,) * 3, bool)
    for sv, sf in w.solids:
        truth |= inside_grid(w.transform.apply(sv), sf, R)
    return truth


# ----------------------------------------------------------------------------- one measurement (subprocess)


def worker(spec: dict) -> dict:
    import numpy as np

    cache = Path(spec["cache"])
    v, f = load_mesh(spec["mesh"], cache)
    R = spec["R"]
    task = spec["task"]
    times = []
    result: dict = {}
    if task == "sdf":
        method = spec["method"]
        if method == "pysdf":
            import pysdf

            from spodify.encoder.sdf import grid_points

            pts = grid_points(R).astype(np.float32)
            base = current_rss_mb()
            for _ in range(spec["repeats"]):
                t = time.perf_counter()
                sdf = pysdf.SDF(v.astype(np.float32), f.astype(np.uint32))
                grid = -sdf(pts).reshape(R, R, R)  # pysdf: positive inside
                times.append(time.perf_counter() - t)
                del sdf
        else:
            from spodify.encoder.sdf import sdf_grid

            base = current_rss_mb()
            for _ in range(spec["repeats"]):
                t = time.perf_counter()
                grid = sdf_grid(v, f, R, method=method, workers=spec.get("threads"))
                times.append(time.perf_counter() - t)
        if spec.get("save"):
            np.save(spec["save"], grid.astype(np.float32))
    elif task == "wild":  # one damaged mesh: our SDF (sign rule), its inside test alone, pysdf; sign agreement
        from spodify.encoder.sdf import grid_points, inside_grid, sdf_grid

        truth = wild_truth(spec["mesh"], R, cache)
        method = spec["method"]
        base = current_rss_mb()
        for _ in range(spec["repeats"]):
            t = time.perf_counter()
            if method == "pysdf":
                import pysdf

                grid = -pysdf.SDF(v.astype(np.float32), f.astype(np.uint32))(grid_points(R).astype(np.float32)).reshape(R, R, R)
            else:
                grid = sdf_grid(v, f, R, workers=spec.get("threads"), sign=method)
            times.append(time.perf_counter() - t)
        if method != "pysdf":
            it = []
            for _ in range(spec["repeats"]):
                t = time.perf_counter()
                inside_grid(v, f, R, sign=method, workers=spec.get("threads"), distance=np.abs(grid))
                it.append(time.perf_counter() - t)
            result["inside_seconds"] = min(it)
        result["sign_agree"] = float(np.mean((grid < 0) == truth))
        result["inside_share"] = float(np.mean(grid < 0))
        result["truth_share"] = float(truth.mean())
    elif task == "dwt_store":
        from spodify.encoder.sdf import sdf_grid
        from spodify.encoder.store import CoefficientStore
        from spodify.encoder.wavelet import dwt_lowpass

        grid = sdf_grid(v, f, R, workers=spec.get("threads"))
        grid = (0.5 * np.tanh(grid) - 0.5).astype(np.float32)  # the default limiter, k = 1
        base = current_rss_mb()
        for _ in range(spec["repeats"]):
            t = time.perf_counter()
            coeffs = dwt_lowpass(grid)
            times.append(time.perf_counter() - t)
        import pywt

        ptimes = []
        for _ in range(spec["repeats"]):  # the baseline: PyWavelets' dwt axis by axis, approximation kept
            t = time.perf_counter()
            ref = grid
            for axis in range(3):
                ref = pywt.dwt(ref, "coif1", mode="symmetric", axis=axis)[0]
            ptimes.append(time.perf_counter() - t)
        result["pywt_seconds"] = min(ptimes)
        result["pywt_max_diff"] = float(np.abs(ref - coeffs).max())
        wtimes = []
        with tempfile.TemporaryDirectory() as tmp:
            store = CoefficientStore(tmp, {"resolution": R, "wavelet": "coif1", "limiter": "tanh"})
            for i in range(spec["repeats"]):
                t = time.perf_counter()
                store.write(store.key(f"{spec['mesh']}-{i}"), coeffs.reshape(-1), {"source": spec["mesh"], "resolution": R})
                wtimes.append(time.perf_counter() - t)
        result["store_seconds"] = min(wtimes)
        result["coeff_shape"] = list(coeffs.shape)
    elif task == "svd":
        from spodify.encoder.basis import fit_spectral_basis

        n, c = spec["n"], spec["c"]
        m = c**3
        rng = np.random.default_rng(0)
        rank = spec.get("max_rank")
        with tempfile.TemporaryDirectory(dir=spec.get("tmpdir")) as tmp:
            if m * n * 4 <= 2 * 2**30:  # in memory
                X = (rng.standard_normal((n, 64), dtype=np.float32) @ rng.standard_normal((64, m), dtype=np.float32)).astype(np.float32)
                X += 0.01 * rng.standard_normal((n, m), dtype=np.float32)
                src = X
                basis_out = None
            else:  # on disk, read by column blocks like a coefficient store (nothing stays mapped)
                path = Path(tmp) / "X.npy"
                with open(path, "wb") as fh:  # sequential writes: the data never counts as this process' RSS
                    np.lib.format.write_array_header_1_0(fh, {"descr": "<f4", "fortran_order": False, "shape": (n, m)})
                    for a in range(0, n, 25):
                        fh.write(rng.standard_normal((min(25, n - a), m), dtype=np.float32).tobytes())

                def src(a: int, b: int) -> np.ndarray:
                    X = np.load(path, mmap_mode="r")
                    out = np.array(X[:, a:b])
                    del X  # unmapped: the pages read leave this process
                    return out

                basis_out = Path(tmp) / "basis.npy"
            base = current_rss_mb()
            t = time.perf_counter()
            fit = fit_spectral_basis(src, n=n, m=m, max_rank=rank, basis_out=basis_out, progress=False) if callable(src) else fit_spectral_basis(src, max_rank=rank, progress=False)
            times.append(time.perf_counter() - t)
            result["rank"] = int(fit.singular_values.shape[0])
            del fit, src
    else:
        raise ValueError(task)
    result.update({"seconds": min(times), "all_seconds": times, "rss_base_mb": base, "rss_peak_mb": rss_mb()})
    return result


def run_worker(spec: dict, timeout: float = 7200) -> dict:
    env = dict(os.environ)
    if spec.get("threads"):
        env["SPODIFY_SDF_THREADS"] = str(spec["threads"])
    p = subprocess.run([sys.executable, __file__, "--worker", json.dumps(spec)], capture_output=True, text=True, env=env, timeout=timeout)
    if p.returncode != 0:
        return {"error": (p.stderr or p.stdout).strip().splitlines()[-1] if (p.stderr or p.stdout) else f"exit {p.returncode}"}
    return json.loads(p.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- accuracy


def accuracy(fast_path: Path, exact_path: Path, mesh: str, R: int, cache: Path) -> dict:
    import numpy as np

    from spodify.encoder import sdf as S

    fast = np.load(fast_path).astype(np.float64)
    exact = np.load(exact_path).astype(np.float64)
    h = 1.0 / R
    ref = np.abs(exact).reshape(-1)
    fa = np.abs(fast).reshape(-1)
    # pcu very rarely returns a farther triangle for a query on the grid: brute force
    # wherever the exact distance is above the fast one (the fast far field is an upper
    # bound) or the two disagree in the band
    odd = np.flatnonzero((fa < ref - 1e-7) | ((ref <= 2.5 * h) & (np.abs(fa - ref) > 1e-7)))
    n_fixed = 0
    if len(odd) > 20000:  # keep the brute force bounded: the largest discrepancies first
        odd = odd[np.argsort(-np.abs(fa[odd] - ref[odd]))[:20000]]
    if len(odd):
        v, f = load_mesh(mesh, cache)
        fr = S._Frames(v, f)
        p = S.grid_points(R)[odd] if R <= 128 else _points(R, odd)
        bf = np.empty(len(odd))
        step = max(1, (1 << 22) // len(f))
        for a in range(0, len(odd), step):
            q = p[a : a + step]
            P = np.repeat(q, len(f), 0)
            T = np.tile(np.arange(len(f)), len(q))
            bf[a : a + step] = np.linalg.norm(P - fr.closest_points(P, T), axis=1).reshape(len(q), len(f)).min(1)
        n_fixed = int(np.sum(bf < ref[odd] - 1e-9))
        ref[odd] = np.minimum(ref[odd], bf)
    ref = ref.reshape(R, R, R)
    err = np.abs(np.abs(fast) - ref)
    near = ref <= 2 * h
    sign_diff = int(np.sum(((fast < 0) != (exact < 0)) & (ref > 1e-6)))
    return {
        "band_max": float(err[near].max()),
        "far_max_vox": float(err[~near].max() / h),
        "far_p999_vox": float(np.quantile(err[~near], 0.999) / h),
        "sign_diff": sign_diff,
        "pcu_fixed": n_fixed,
    }


def _points(R: int, idx):
    import numpy as np

    from spodify.encoder.sdf import grid_coordinates

    g = grid_coordinates(R)
    i, j, k = np.unravel_index(idx, (R, R, R))
    return np.stack([g[i], g[j], g[k]], 1)


# ----------------------------------------------------------------------------- main


def fmt(x, spec="{:.3f}") -> str:
    if x is None:
        return "–"
    if isinstance(x, str):
        return x
    return spec.format(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--meshes", nargs="+", default=["fandisk_large", "chair"])
    ap.add_argument("--repeats", type=int, default=2, help="runs per fast/DWT measurement (min is reported)")
    ap.add_argument("--slow-repeats", type=int, default=1, help="runs per exact/pysdf measurement")
    ap.add_argument("--exact-max", type=int, default=256, help="skip the exact (pcu) SDF above this R (it takes minutes at 256)")
    ap.add_argument("--no-pysdf", action="store_true")
    ap.add_argument("--threads", type=int, default=None, help="threads for the fast SDF (default: all CPUs of this process)")
    ap.add_argument("--cache", type=Path, default=ROOT / ".cache" / "bench")
    ap.add_argument("--svd", action="store_true", help="also time fit_spectral_basis")
    ap.add_argument("--svd-only", action="store_true")
    ap.add_argument("--svd-n", type=int, default=1000)
    ap.add_argument("--svd-m", type=int, default=34, help="c, with m = c³ coefficients (34 for R=64, 130 for R=256)")
    ap.add_argument("--svd-rank", type=int, default=None, help="max rank (default: all)")
    ap.add_argument("--json", type=Path, help="also write all measurements here")
    ap.add_argument("--wild", nargs="*", metavar="CGAL_MESH", help="instead: damaged copies of these CGAL meshes "
                    "(spodify.data.wild: soup, flipped, overlap, holes, clean), ours against pysdf (default: elephant fandisk)")
    ap.add_argument("--wild-cases", nargs="+", default=["clean", "soup", "flipped", "overlap", "holes"])
    ap.add_argument("--wild-rules", nargs="+", default=["repaired"], help="our sign rules to time (spodify.encoder.sdf.SIGN_RULES)")
    args = ap.parse_args()

    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return

    try:
        import pysdf  # noqa: F401

        have_pysdf = not args.no_pysdf
    except ImportError:
        have_pysdf = False
    cache = args.cache
    cpus = len(os.sched_getaffinity(0))
    print(f"# encode benchmark — {cpus} CPUs, fast SDF threads: {args.threads or cpus}, load average {os.getloadavg()[0]:.1f}")
    print(f"# python {sys.version.split()[0]}; pysdf: {'yes' if have_pysdf else 'not importable (skipped)'}")
    rows = []
    if args.wild is not None:
        wild_main(args, cache, have_pysdf)
        return
    if not args.svd_only:
        work = Path(tempfile.mkdtemp(prefix="spodify-bench-"))
        try:
            for mesh in args.meshes:
                v, f = load_mesh(mesh, cache)
                for R in args.resolutions:
                    base = {"cache": str(cache), "mesh": mesh, "R": R, "task": "sdf", "threads": args.threads}
                    fast_path, exact_path = work / f"{mesh}-{R}-fast.npy", work / f"{mesh}-{R}-exact.npy"
                    row = {"mesh": mesh, "faces": len(f), "R": R}
                    row["fast"] = run_worker({**base, "method": "fast", "repeats": args.repeats, "save": str(fast_path)})
                    if R <= args.exact_max:
                        row["exact"] = run_worker({**base, "method": "exact", "repeats": args.slow_repeats, "save": str(exact_path)})
                    if have_pysdf:
                        row["pysdf"] = run_worker({**base, "method": "pysdf", "repeats": args.slow_repeats})
                    row["dwt"] = run_worker({**base, "task": "dwt_store", "repeats": args.repeats})
                    if exact_path.exists() and fast_path.exists():
                        row["acc"] = accuracy(fast_path, exact_path, mesh, R, cache)
                    for p in (fast_path, exact_path):
                        p.unlink(missing_ok=True)
                    rows.append(row)
                    print(f"  done {mesh} R={R}: " + json.dumps({k: row[k].get("seconds") for k in ("fast", "exact", "pysdf") if k in row}), file=sys.stderr, flush=True)
        finally:
            shutil.rmtree(work, ignore_errors=True)

        print()
        print("| mesh | faces | R | SDF fast s | SDF exact (pcu) s | pysdf s | pysdf / fast | fast peak MB (base) | exact peak MB | pysdf peak MB "
              "| max err band | max err elsewhere (voxels) | signs ≠ exact | DWT s | DWT pywt s | store write s |")
        print("|" + "---|" * 16)
        for r in rows:
            sec = lambda k: r.get(k, {}).get("seconds")  # noqa: E731
            peak = lambda k: r.get(k, {}).get("rss_peak_mb")  # noqa: E731
            ratio = sec("pysdf") / sec("fast") if sec("pysdf") and sec("fast") else None
            acc = r.get("acc", {})
            fastmem = f"{peak('fast'):.0f} ({r['fast']['rss_base_mb']:.0f})" if peak("fast") else "–"
            print(
                f"| {r['mesh']} | {r['faces']} | {r['R']} | {fmt(sec('fast'))} | {fmt(sec('exact'), '{:.2f}')} | {fmt(sec('pysdf'), '{:.2f}')} "
                f"| {fmt(ratio, '{:.1f}×')} | {fastmem} | {fmt(peak('exact'), '{:.0f}')} | {fmt(peak('pysdf'), '{:.0f}')} "
                f"| {fmt(acc.get('band_max'), '{:.1e}')} | {fmt(acc.get('far_max_vox'), '{:.3f}')} | {fmt(acc.get('sign_diff'), '{}')} "
                f"| {fmt(sec('dwt'), '{:.3f}')} | {fmt(r.get('dwt', {}).get('pywt_seconds'), '{:.3f}')} | {fmt(r.get('dwt', {}).get('store_seconds'), '{:.4f}')} |"
            )
        errs = [(r["mesh"], r["R"], k, r[k]["error"]) for r in rows for k in ("fast", "exact", "pysdf", "dwt") if k in r and "error" in r[k]]
        for e in errs:
            print(f"  error: {e}")
    if args.svd or args.svd_only:
        spec = {"task": "svd", "cache": str(cache), "mesh": "chair", "R": 0, "n": args.svd_n, "c": args.svd_m, "max_rank": args.svd_rank, "repeats": 1}
        res = run_worker(spec, timeout=4 * 3600)
        print()
        print("| SVD (Gram route) | n | m | rank | seconds | peak MB (base) |")
        print("|---|---|---|---|---|---|")
        if "error" in res:
            print(f"| fit_spectral_basis | {args.svd_n} | {args.svd_m}³ | – | error: {res['error']} | – |")
        else:
            print(f"| fit_spectral_basis | {args.svd_n} | {args.svd_m}³ = {args.svd_m ** 3} | {res['rank']} | {res['seconds']:.2f} | {res['rss_peak_mb']:.0f} ({res['rss_base_mb']:.0f}) |")
        rows.append({"svd": res})
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


def wild_main(args, cache: Path, have_pysdf: bool) -> None:
    """Time per mesh and sign agreement with the clean original for damaged CGAL meshes;
    each row is printed as soon as it is measured."""
    cols = args.wild_rules + (["pysdf"] if have_pysdf else [])
    print()
    print("| mesh | case | faces | R | " + " | ".join(f"{c} SDF s | {c} inside s | {c} signs = clean" for c in args.wild_rules)
          + (" | pysdf s | pysdf signs = clean | pysdf / ours" if have_pysdf else "") + " |")
    print("|" + "---|" * (4 + 3 * len(args.wild_rules) + (3 if have_pysdf else 0)), flush=True)
    rows = []
    for base in args.wild or ["elephant", "fandisk"]:
        for case in args.wild_cases:
            mesh = f"{base}/{case}"
            _, f = load_mesh(mesh, cache)
            for R in args.resolutions:
                spec = {"cache": str(cache), "mesh": mesh, "R": R, "task": "wild", "threads": args.threads}
                r = {"mesh": base, "case": case, "faces": len(f), "R": R}
                for rule in args.wild_rules:
                    r[rule] = run_worker({**spec, "method": rule, "repeats": args.repeats})
                if have_pysdf:
                    r["pysdf"] = run_worker({**spec, "method": "pysdf", "repeats": args.slow_repeats})
                rows.append(r)
                cells = []
                for c in cols:
                    m = r.get(c, {})
                    if "error" in m:
                        cells += ["error", "–"] if c == "pysdf" else ["error", "–", "–"]
                        continue
                    cells.append(fmt(m.get("seconds")))
                    if c != "pysdf":
                        cells.append(fmt(m.get("inside_seconds")))
                    cells.append(fmt(m.get("sign_agree"), "{:.4%}"))
                if have_pysdf:
                    ok = "seconds" in r.get("pysdf", {}) and "seconds" in r.get(args.wild_rules[0], {})
                    cells.append(fmt(r["pysdf"]["seconds"] / r[args.wild_rules[0]]["seconds"], "{:.1f}×") if ok else "–")
                print(f"| {r['mesh']} | {r['case']} | {r['faces']} | {r['R']} | " + " | ".join(cells) + " |", flush=True)
                for c in cols:
                    if "error" in r.get(c, {}):
                        print(f"  error: {mesh} R={R} {c}: {r[c]['error']}", file=sys.stderr, flush=True)
                if args.json:
                    args.json.write_text(json.dumps(rows, indent=2))
    print(f"# load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
