"""Signed distance grids, negative inside, positive outside (DESIGN §2 "Sign").

Grid convention: cell centres, x_i = (i + ½)/R − ½ for i = 0..R−1 on each axis,
array index order (x, y, z). `decode` uses the same convention.

`sdf_grid(..., method=...)`: ``"fast"`` (the default: exact narrow band, closest-triangle
propagation beyond it, sign from the repaired mesh's winding number; compiled in
`spodify.encoder.sdf_kernels`) or ``"exact"`` (point-cloud-utils' closest points, the
reference). How each works, its error bounds and the sign rules: docs/encoder.md,
"How the SDF is computed".
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import point_cloud_utils as pcu

__all__ = [
    "BAND_VOXELS",
    "grid_coordinates",
    "grid_points",
    "winding_number",
    "unsigned_distance",
    "signed_distance",
    "sdf_grid",
    "unsigned_and_inside",
    "unsigned_distance_grid",
    "inside_grid",
    "repair_orientation",
    "SIGN_RULES",
]

BAND_VOXELS = 2.0  # exact distances within this many voxels of the surface


def _workers() -> int:
    """Threads for the fast path: SPODIFY_SDF_THREADS, else OMP_NUM_THREADS, else the CPUs
    this process may use (numba's parallel kernels; 1 = the serial kernels, which never
    start a thread pool — what forked encoder workers use)."""
    for var in ("SPODIFY_SDF_THREADS", "OMP_NUM_THREADS"):
        val = os.environ.get(var)
        if val:
            try:
                return max(1, int(val))
            except ValueError:
                pass
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


_POOL: dict[int, ThreadPoolExecutor] = {}


def _run(tasks: list, workers: int) -> list:
    """Call every zero-argument task, on `workers` threads (a pool kept per size); results in order."""
    if workers <= 1 or len(tasks) <= 1:
        return [t() for t in tasks]
    pool = _POOL.get(workers)
    if pool is None:
        pool = _POOL[workers] = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="spodify-sdf")
    return list(pool.map(lambda t: t(), tasks))


def grid_coordinates(resolution: int) -> np.ndarray:
    """The R cell-centre coordinates along one axis, in [-0.5, 0.5]."""
    return (np.arange(resolution, dtype=np.float64) + 0.5) / resolution - 0.5


def grid_points(resolution: int) -> np.ndarray:
    """(R³, 3) float64 cell centres in C order of an (R, R, R) array."""
    g = grid_coordinates(resolution)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number at `points` (P, 3): ≈ 1 inside, ≈ 0 outside (pcu's fast one)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    return pcu.triangle_soup_fast_winding_number(v, f, np.ascontiguousarray(points, dtype=np.float64))


def unsigned_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, chunk: int = 1 << 20) -> np.ndarray:
    """Exact distance from each point (P, 3) to the nearest triangle, float64 (P,)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    out = np.empty(len(points), dtype=np.float64)
    for a in range(0, len(points), chunk):
        p = np.ascontiguousarray(points[a : a + chunk], dtype=np.float64)
        sd, fid, bary = pcu.signed_distance_to_mesh(p, v, f)
        closest = np.einsum("pk,pkj->pj", bary, v[f[fid]])
        dist = np.linalg.norm(p - closest, axis=1)
        bad = np.flatnonzero(~np.isfinite(dist))
        if len(bad):  # nearly flat triangles give NaN barycentrics: measure that triangle exactly
            tri = np.asarray(fid, dtype=np.int64)[bad]
            fr = _Frames(v, f[tri])
            cp = fr.closest_points(p[bad], np.arange(len(bad)))
            dist[bad] = np.linalg.norm(p[bad] - cp, axis=1)
        out[a : a + chunk] = dist
    return out


def signed_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed distance at `points` (P, 3): negative where the winding number exceeds ½."""
    d = unsigned_distance(vertices, faces, points)
    inside = winding_number(vertices, faces, points) > 0.5
    d[inside] *= -1.0
    return d


def sdf_grid(
    vertices: np.ndarray,
    faces: np.ndarray,
    resolution: int,
    method: str = "fast",
    band: float = BAND_VOXELS,
    workers: int | None = None,
    sign: str = "repaired",
) -> np.ndarray:
    """SDF sampled at the R³ cell centres of [-0.5, 0.5]³, float32 (R, R, R).

    vertices must already be in normalised coordinates (see `normalize`).
    ``method="fast"`` (default) or ``"exact"`` (brute force through pcu, the
    reference); ``band``: voxels around the surface with exact distances (fast only);
    ``workers``: threads for the fast path (default: SPODIFY_SDF_THREADS, else
    OMP_NUM_THREADS, else all CPUs of this process); ``sign``: the inside rule of the
    fast path (`inside_grid`, `SIGN_RULES`); the exact method takes "repaired" (pcu's
    winding number > ½ of the repaired faces) or "winding" (of the faces as given).
    """
    R = int(resolution)
    if method == "exact":
        if sign not in ("repaired", "winding"):
            raise ValueError(f"method='exact' takes sign 'repaired' or 'winding', not {sign!r}")
        v, f = vertices, faces
        if sign == "repaired":  # the same faces the fast path's winding number sees
            V, ff = _merge(*_check_mesh(vertices, faces))
            v, f = V, repair_orientation(V, ff)[0]
        d = signed_distance(v, f, grid_points(R))
        return d.reshape(R, R, R).astype(np.float32)
    if method != "fast":
        raise ValueError(f"unknown SDF method {method!r}; expected 'fast' or 'exact'")
    from spodify.encoder.field_kernels import signed_limited

    dist, inside = unsigned_and_inside(vertices, faces, R, band=band, workers=workers, sign=sign)
    signed_limited(dist.reshape(-1), inside.reshape(-1), 2, 1.0, 0.0, dist.reshape(-1))
    return dist


def unsigned_and_inside(
    vertices: np.ndarray, faces: np.ndarray, resolution: int, band: float = BAND_VOXELS, workers: int | None = None, sign: str = "repaired"
) -> tuple[np.ndarray, np.ndarray]:
    """The two halves of the fast `sdf_grid`: the unsigned distance, float32 (R, R, R), and the
    inside test, bool (R, R, R) (`encode_mesh` applies the sign with the limiter, in one pass)."""
    v, f = _check_mesh(vertices, faces)
    dist = unsigned_distance_grid(v, f, resolution, band=band, workers=workers)
    return dist, inside_grid(v, f, resolution, sign=sign, workers=workers, distance=dist)


def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        raise ValueError("the mesh has no faces")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError("face indices out of range")
    if not np.isfinite(v[np.unique(f)]).all():
        raise ValueError("the mesh has non-finite vertices")
    return v, f


# --------------------------------------------------------------------------- #
# point–triangle distance as linear functions of the point
# --------------------------------------------------------------------------- #
class _Frames:
    """Per triangle: vertices s (F,3,3), unit normal n, inward in-plane edge normals m,
    unit edge directions e (edge i runs from s_i), edge lengths L, and `good`
    (non-degenerate). For a point p with z = n·(p − s_0), σ_i = m_i·(p − s_i),
    τ_i = e_i·(p − s_i):  d² = z² + (0 if all σ_i ≥ 0 else min_i σ_i² + ex_i²),
    ex_i = τ_i − clip(τ_i, 0, L_i). A degenerate triangle (area below 1e-10·L²) is
    replaced by its longest edge with an orthonormal frame around it (good=False)."""

    def __init__(self, v: np.ndarray, f: np.ndarray) -> None:
        s = v[f].astype(np.float64)
        ed = np.stack([s[:, 1] - s[:, 0], s[:, 2] - s[:, 1], s[:, 0] - s[:, 2]], 1)
        L = np.linalg.norm(ed, axis=2)
        N = np.cross(ed[:, 0], s[:, 2] - s[:, 0])
        nn = np.linalg.norm(N, axis=1)
        Lmax = L.max(1)
        good = nn > 1e-10 * Lmax**2
        n = N / np.where(good, nn, 1.0)[:, None]
        e = ed / np.where(L > 0, L, 1.0)[:, :, None]
        bad = np.flatnonzero(~good)
        if len(bad):
            il = L[bad].argmax(1)
            p0 = s[bad, il]
            p1 = s[bad, (il + 1) % 3]
            seg = p1 - p0
            ls = np.linalg.norm(seg, axis=1)
            dirn = np.where(ls[:, None] > 0, seg / np.where(ls > 0, ls, 1.0)[:, None], np.array([1.0, 0.0, 0.0]))
            helper = np.eye(3)[np.abs(dirn).argmin(1)]
            pn = np.cross(dirn, helper)
            pn /= np.linalg.norm(pn, axis=1)[:, None]
            s[bad] = np.stack([p0, p1, p1], 1)
            e[bad] = np.stack([dirn, dirn, -dirn], 1)
            L[bad] = np.stack([ls, np.zeros_like(ls), ls], 1)
            n[bad] = pn
        self.s, self.n, self.e, self.L, self.good = s, n, e, L, good
        self.m = np.cross(n[:, None, :], e)

    def table(self, dtype=np.float64) -> np.ndarray:
        """(F, 34) rows: s0, s1, s2, n, m0, m1, m2, e0, e1, e2 (3 each), L (3), good."""
        cols = [self.s[:, 0], self.s[:, 1], self.s[:, 2], self.n, self.m[:, 0], self.m[:, 1], self.m[:, 2], self.e[:, 0], self.e[:, 1], self.e[:, 2], self.L]
        t = np.concatenate(cols + [self.good[:, None].astype(np.float64)], 1)
        return np.ascontiguousarray(t, dtype=dtype)

    def closest_points(self, p: np.ndarray, tri: np.ndarray, dtype=np.float64, chunk: int = 1 << 15, workers: int = 1) -> np.ndarray:
        """Closest points (P, 3) on triangles `tri` (P,) to points p (P, 3), in `dtype`."""
        key = np.dtype(dtype).str
        if getattr(self, "_tabs", None) is None:
            self._tabs = {}
        if key not in self._tabs:
            self._tabs[key] = self.table(dtype)
        tab = self._tabs[key]
        p = np.asarray(p, dtype=dtype)
        out = np.empty((len(p), 3), dtype=dtype)
        zero = dtype(0)
        _run([lambda a=a: self._closest_chunk(p, tri, tab, out, a, min(len(p), a + chunk), dtype, zero) for a in range(0, len(p), chunk)], workers)
        return out

    @staticmethod
    def _closest_chunk(p, tri, tab, out, a, b, dtype, zero) -> None:
        T = np.ascontiguousarray(tab[tri[a:b]].T)  # (34, n): one row gather per point
        px, py, pz = p[a:b, 0], p[a:b, 1], p[a:b, 2]
        inside = T[33] > 0.5
        best = fx = fy = fz = None
        for i in range(3):
            qx, qy, qz = px - T[3 * i], py - T[3 * i + 1], pz - T[3 * i + 2]
            mi, ei = 12 + 3 * i, 21 + 3 * i
            inside &= (T[mi] * qx + T[mi + 1] * qy + T[mi + 2] * qz) >= zero
            tau = np.clip(T[ei] * qx + T[ei + 1] * qy + T[ei + 2] * qz, zero, T[30 + i])
            cx, cy, cz = T[3 * i] + tau * T[ei], T[3 * i + 1] + tau * T[ei + 1], T[3 * i + 2] + tau * T[ei + 2]
            dd = (px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2
            if best is None:
                best, fx, fy, fz = dd, cx, cy, cz
            else:  # arithmetic selects: no branch-heavy masked copies
                w = (dd < best).astype(dtype)
                best = best + w * (dd - best)
                fx, fy, fz = fx + w * (cx - fx), fy + w * (cy - fy), fz + w * (cz - fz)
        z = T[9] * (px - T[0]) + T[10] * (py - T[1]) + T[11] * (pz - T[2])
        w = inside.astype(dtype)
        out[a:b, 0] = fx + w * (px - z * T[9] - fx)
        out[a:b, 1] = fy + w * (py - z * T[10] - fy)
        out[a:b, 2] = fz + w * (pz - z * T[11] - fz)


# --------------------------------------------------------------------------- #
# unsigned distance, compiled: exact band + closest-triangle propagation
# --------------------------------------------------------------------------- #
_SWEEP_CYCLES = 3  # at most this many rounds of ±x, ±y, ±z passes (stops when nothing changes)
_PROPAGATE_TOL = 0.03  # improvements smaller than this (voxels) are kept but not propagated
_EXACT_BUDGET = 1 << 24  # the pyramid's exact (brute-force) grid: the largest with cells × faces ≤ this


def unsigned_distance_grid(vertices: np.ndarray, faces: np.ndarray, resolution: int, band: float = BAND_VOXELS, workers: int | None = None) -> np.ndarray:
    """Unsigned distance at the R³ cell centres, float32 (R, R, R): exact within
    `band` voxels of the surface, closest-triangle propagation elsewhere (module doc)."""
    v, f = _check_mesh(vertices, faces)
    W = _workers() if workers is None else max(1, int(workers))
    fr = _Frames(v, f)
    R = int(resolution)
    exact_at = R  # the brute-force grid: the finest level of R, R/2, R/4, … within budget
    while exact_at % 2 == 0 and exact_at > 16 and exact_at**3 * len(f) > _EXACT_BUDGET:
        exact_at //= 2
    if _FAR_FIELD == "sweeps":
        D2, _ = _udf_level(fr, fr.table(np.float64), _spheres(fr), R, band, W, exact_at=exact_at)
        return np.sqrt(D2).astype(np.float32).reshape((R,) * 3)
    return _far_field_from_coarse(fr, R, band, W, exact_at).reshape((R,) * 3)


# The far field beyond the exact band (docs/encoder.md "How the SDF is computed"): "coarse8" (the
# default, encoder version 5): the levels below R start each cell from the nearest of the triangles of
# the 8 coarser cells around it, then sweep; the last level R takes those 8 cells' triangles and runs no
# sweep, and where all 8 share one triangle and lie ≥ _INTERP_FROM voxels away, interpolates their
# distances. "sweeps" (encoder versions 3–4, kept for measurement): every level starts from its parent
# cell's triangle and sweeps.
_FAR_FIELD = "coarse8"
_LOWER_SWEEPS = 1  # rounds of sweeps on the levels below R (more measured no better)
_WIDE_FROM = 4  # a block whose 8 coarse cells hold this many distinct triangles also tries those of the 4³ around (3: sphere 96 0.097 vs 0.125 voxels, +0.04 s at 256³)
_INTERP_FROM = 6.0  # voxels: one shared triangle and all 8 coarse distances ≥ this → interpolate (error ≤ 0.125 voxels)


def _far_field_from_coarse(fr: "_Frames", R: int, band: float, W: int, exact_at: int) -> np.ndarray:
    """Distances (R³,) float32 of the R-grid: exact within `band` voxels; the levels below R
    as in `_udf_level` but each started from the 8 coarse cells around a cell (`from_coarse8`);
    the last level from its coarser grid alone, without sweeps (`sdf_kernels.from_coarse8`)."""
    from spodify.encoder import sdf_kernels as K

    tab = fr.table(np.float64)
    sph = _spheres(fr)
    if R <= exact_at or R % 2:
        D2, _ = _udf_level(fr, tab, sph, R, band, W, exact_at=R)
        return np.sqrt(D2).astype(np.float32)
    D2c, Tc = _udf_level(fr, tab, sph, R // 2, band, W, exact_at=exact_at, start8=True)
    Dc = np.sqrt(D2c).astype(np.float32)
    del D2c
    D, T = _band_level(fr, tab, R, band, W, want_t=False)
    parallel = W > 1 and R >= 128
    Rc = R // 2
    skip = np.empty((Rc + 1,) * 3, np.bool_)
    K.interpolated_blocks(Dc.reshape((Rc,) * 3), Tc.reshape((Rc,) * 3), np.float32(_INTERP_FROM / R), skip)
    (K.from_coarse8 if parallel else K.from_coarse8_serial)(tab, sph, Dc, Tc, Rc, D, T, R, skip, True, _WIDE_FROM)
    del Tc
    a = np.empty((Rc * Rc, R), np.float32)  # the trilinear upsampling of Dc, axis by axis, merged into D
    K.upsample_last(Dc.reshape(Rc * Rc, Rc), a)
    b = np.empty((Rc, R, R), np.float32)
    K.upsample_mid(a.reshape(Rc, Rc, R), b)
    del a
    K.upsample_merge(b.reshape(Rc, R * R), D.reshape(R, R * R))
    return D


def _threaded(workers: int, large_enough: bool) -> bool:
    """Whether a kernel runs its threaded (numba prange) version: more than one worker and a grid
    `large_enough` to repay the thread hand-offs. If so, numba's threads are set to the workers
    (at most NUMBA_NUM_THREADS)."""
    if workers <= 1 or not large_enough:
        return False
    import numba

    numba.set_num_threads(min(workers, numba.config.NUMBA_NUM_THREADS))
    return True


def _band_level(
    fr: "_Frames", tab: np.ndarray, R: int, band: float, W: int, want_t: bool = True, dtype=np.float32
) -> tuple[np.ndarray, np.ndarray]:
    """The exact band of the R-grid: squared distances (R³,) of `dtype`, inf off the band, and
    closest triangles (R³,) int32, −1 off the band (a (0,) array when not `want_t`). Sets
    numba's threads to W where the grid is large enough to run the threaded kernels."""
    from spodify.encoder import sdf_kernels as K

    r = max(float(band), 0.5) * (1.0 / R) * (1.0 + 1e-6)  # as written before: the same bits
    parallel = _threaded(W, R >= 128)  # thread hand-offs cost more than they save on small grids
    lo = np.clip(np.ceil((fr.s.min(1) - r + 0.5) * R - 0.5), 0, R - 1).astype(np.int64)
    hi = np.clip(np.floor((fr.s.max(1) + r + 0.5) * R - 0.5), 0, R - 1).astype(np.int64)
    D2 = np.full(R**3, np.inf, dtype)
    T = np.full(R**3 if want_t else 0, -1, np.int32)
    slabs = np.unique(np.linspace(0, R, min(R, 8 * W) + 1).astype(np.int64))
    (K.band if parallel else K.band_serial)(tab, lo, hi, R, r, D2, T, slabs)
    return D2, T


def _spheres(fr: "_Frames") -> np.ndarray:
    """(F, 4) a bounding sphere of every triangle: centroid, radius (slightly grown)."""
    cen = fr.s.mean(1)
    return np.concatenate([cen, np.linalg.norm(fr.s - cen[:, None], axis=2).max(1, keepdims=True) * (1 + 1e-9) + 1e-12], 1)


def _triangle_groups(fr: "_Frames", sph: np.ndarray, size: int = 32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangles sorted along a Morton curve of their centroids, in groups of `size`:
    (order (F,), group starts (G + 1,), group bounding spheres (G, 4))."""
    q = np.clip(((sph[:, :3] + 0.5) * 1024).astype(np.int64), 0, 1023)
    code = np.zeros(len(q), np.int64)
    for b in range(10):
        for a in range(3):
            code |= ((q[:, a] >> b) & 1) << (3 * b + a)
    order = np.argsort(code, kind="stable").astype(np.int64)
    gstart = np.arange(0, len(order) + size, size).clip(max=len(order))
    gstart = np.unique(gstart).astype(np.int64)
    S, counts = sph[order], np.diff(gstart)
    centre = np.add.reduceat(S[:, :3], gstart[:-1], axis=0) / counts[:, None]
    reach = np.linalg.norm(S[:, :3] - np.repeat(centre, counts, axis=0), axis=1) + S[:, 3]
    radius = np.maximum.reduceat(reach, gstart[:-1]) * (1 + 1e-9) + 1e-12
    return order, gstart, np.concatenate([centre, radius[:, None]], 1)


def _udf_level(fr: "_Frames", tab: np.ndarray, sph: np.ndarray, R: int, band: float, W: int, exact_at: int = 16, start8: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(D2 (R³,) float64, T (R³,) int32) on the R-grid: exact band, start from the
    R/2 grid (recursively) above `exact_at` (exact there), closest-triangle sweeps."""
    from spodify.encoder import sdf_kernels as K

    h = 1.0 / R
    parallel = W > 1 and R >= 128  # thread hand-offs cost more than they save on small grids
    Tc = None
    if R > exact_at and R % 2 == 0:  # coarser grids only seed this one: a thin band does
        D2c, Tc = _udf_level(fr, tab, sph, R // 2, 1.0 if not start8 else band, W, exact_at, start8)
    D2, T = _band_level(fr, tab, R, band, W, dtype=np.float64)
    fixed = np.isfinite(D2)
    coarsest = Tc is None
    if not coarsest:
        if start8:  # the nearest of the 8 coarse cells' triangles around each cell
            (K.from_coarse8 if parallel else K.from_coarse8_serial)(tab, sph, D2c, Tc, R // 2, D2, T, R, np.zeros((0, 0, 0), np.bool_), False, _WIDE_FROM)
        else:
            (K.from_coarse if parallel else K.from_coarse_serial)(tab, Tc, R // 2, D2, T, fixed, R)
        del Tc, D2c
    # every triangle seeds the cell nearest its centroid (so no part is ever missed,
    # and a mesh whose band holds no cell still propagates)
    c = np.clip(np.floor((fr.s.mean(1) + 0.5) * R), 0, R - 1).astype(np.int64)
    cidx = (c[:, 0] * R + c[:, 1]) * R + c[:, 2]
    free = ~fixed[cidx]
    if free.any():
        g = grid_coordinates(R)
        ci, tri = cidx[free], np.flatnonzero(free)
        p = np.stack([g[c[free, 0]], g[c[free, 1]], g[c[free, 2]]], 1)
        d2 = np.sum((p - fr.closest_points(p, tri)) ** 2, axis=1)
        better = d2 < D2[ci]
        ci, tri, d2 = ci[better], tri[better], d2[better]
        np.minimum.at(D2, ci, d2)
        win = D2[ci] == d2
        T[ci[win]] = tri[win].astype(np.int32)
    stamp = np.zeros(R**3, np.int32)
    bstamp = np.zeros(-(-R // K._B) ** 3, np.int32)
    sweep = K.sweep if parallel else K.sweep_serial
    last = {}
    P = 0
    for _ in range(1 if coarsest else (_LOWER_SWEEPS if start8 else _SWEEP_CYCLES)):
        changed = 0
        for axis in (0, 1, 2):
            for forward in (True, False):
                P += 1
                changed += sweep(tab, sph, D2, T, fixed, stamp, bstamp, P, last.get((axis, forward), -1), _PROPAGATE_TOL * h, R, axis, forward)
                last[(axis, forward)] = P
        if changed == 0:
            break
    if coarsest:  # exact everywhere (brute force, pruned by the propagated upper bounds)
        order, gstart, gsph = _triangle_groups(fr, sph)
        (K.exact_grid if parallel else K.exact_grid_serial)(tab, sph, gsph, gstart, order, D2, T, fixed, R)
    return D2, T


# --------------------------------------------------------------------------- #
# sign: exact generalised winding number through a closed chain
# --------------------------------------------------------------------------- #
def _merge(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices at identical positions; drop faces that then repeat a vertex.
    Returns (V (V', 3), faces (F', 3) int64 into V)."""
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]))  # np.unique(v, axis=0)'s order, 10× faster
    sv = v[order]
    new = np.r_[True, np.any(sv[1:] != sv[:-1], axis=1)]
    V = sv[new]
    inv = np.empty(len(v), np.int64)
    inv[order] = np.cumsum(new) - 1
    ff = inv[f]
    ff = ff[(ff[:, 0] != ff[:, 1]) & (ff[:, 1] != ff[:, 2]) & (ff[:, 2] != ff[:, 0])]
    return V, ff


def repair_orientation(V: np.ndarray, ff: np.ndarray) -> tuple[np.ndarray, dict]:
    """Orient every connected part consistently and outward.

    Parts are connected through edges used by exactly two faces (a non-manifold edge
    separates parts). Within a part, faces are reversed so that each such edge is
    used once in each direction (breadth-first from the part's first face); then a
    part whose signed volume (about its own centroid) is negative is reversed whole.
    Returns (faces, stats): the same array object when nothing needed reversing;
    stats = {"parts", "reversed_faces", "inconsistent_edges"} (edges left used twice
    in one direction: a non-orientable part)."""
    from spodify.encoder import sdf_kernels as K

    F, nv = len(ff), len(V)
    if F == 0:
        return ff, {"parts": 0, "reversed_faces": 0, "inconsistent_edges": 0}
    E = np.stack([ff, np.roll(ff, -1, axis=1)], -1).reshape(-1, 2)
    key = np.minimum(E[:, 0], E[:, 1]) * nv + np.maximum(E[:, 0], E[:, 1])
    order = np.argsort(key, kind="stable")
    ks = key[order]
    first = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    count = np.diff(np.r_[first, len(ks)])
    pair = first[count == 2]
    e1, e2 = order[pair], order[pair + 1]
    same = E[e1, 0] == E[e2, 0]
    f1, f2 = e1 // 3, e2 // 3
    src = np.concatenate([f1, f2])
    dst = np.concatenate([f2, f1])
    flp = np.concatenate([same, same])
    o = np.argsort(src, kind="stable")
    start = np.searchsorted(src[o], np.arange(F + 1))
    flip, comp = K.orient_faces(F, start.astype(np.int64), dst[o].astype(np.int64), flp[o])
    fo = np.where(flip[:, None], ff[:, ::-1], ff)
    ncomp = int(comp.max()) + 1 if F else 0
    tri = V[fo]
    cnt = np.bincount(comp, minlength=ncomp).astype(np.float64)
    ref = np.stack([np.bincount(comp, tri[:, 0, a], ncomp) for a in range(3)], 1) / np.maximum(cnt, 1)[:, None]
    a, b, c = (tri[:, i] - ref[comp] for i in range(3))
    vol = np.bincount(comp, np.einsum("ij,ij->i", a, np.cross(b, c)), ncomp)
    flip ^= vol[comp] < 0
    bad = int(np.sum(same != (flip[f1] != flip[f2])))
    stats = {"parts": ncomp, "reversed_faces": int(flip.sum()), "inconsistent_edges": bad}
    if not flip.any():
        return ff, stats
    return np.where(flip[:, None], ff[:, ::-1], ff), stats


def _closed_chain(v: np.ndarray, f: np.ndarray, repair: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge duplicate vertices and close the mesh algebraically.

    Returns (V, T, ncap): vertices, triangles of S followed by `ncap` cap
    triangles such that S + caps has no boundary (every directed edge cancels).
    Each boundary loop is capped by a fan from its vertex centroid. `repair`:
    orient the parts first (`repair_orientation`)."""
    V, ff = _merge(v, f)
    if repair:
        ff, _ = repair_orientation(V, ff)
    return _close(V, ff)


def _boundary_edges(ff: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """The directed boundary edges (src, dst) of merged faces ff over nv vertices: each undirected
    edge's net use (+1 per use as lo → hi, −1 per hi → lo), repeated |net| times in its net direction;
    empty where every edge is used once each way (a closed surface)."""
    E = np.stack([ff, np.roll(ff, -1, axis=1)], -1).reshape(-1, 2)
    lo, hi = E.min(1), E.max(1)
    sgn = np.where(E[:, 0] < E[:, 1], 1, -1)
    uk, inv2 = np.unique(lo * nv + hi, return_inverse=True)
    net = np.zeros(len(uk), np.int64)
    np.add.at(net, inv2.reshape(-1), sgn)
    nz = np.flatnonzero(net)
    blo, bhi, bn = uk[nz] // nv, uk[nz] % nv, net[nz]
    mult = np.abs(bn)
    return np.repeat(np.where(bn > 0, blo, bhi), mult), np.repeat(np.where(bn > 0, bhi, blo), mult)


def _close(V: np.ndarray, ff: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The caps of `_closed_chain` for merged faces ff."""
    nv = len(V)
    src, dst = _boundary_edges(ff, nv)
    if len(src) == 0:
        return V, ff, 0
    loops = _edge_cycles(src, dst, nv)
    caps = []
    apex = []
    for k, loop in enumerate(loops):
        a = nv + k
        apex.append(V[src[loop]].mean(0))
        caps.append(np.stack([dst[loop], src[loop], np.full(len(loop), a)], 1))
    V = np.concatenate([V, np.array(apex)])
    C = np.concatenate(caps)
    return V, np.concatenate([ff, C]), len(C)


def _close_balanced(V: np.ndarray, ff: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """Caps like `_close`'s, but each boundary loop p_0 … p_{L−1} triangulated by
    balanced diagonals instead of a fan: (p_a, p_m, p_b) with m = ⌊(a + b)/2⌋,
    recursively on (a, m) and (m, b), from (0, L − 1). Same boundary (the diagonals
    cancel), no new vertex, L − 2 triangles, and each as compact as its span of the
    loop (a fan's are as long as the loop is wide), which is what a tree over the caps
    needs. Returns (V, T, ncap, loop id of every cap triangle)."""
    nv = len(V)
    src, dst = _boundary_edges(ff, nv)
    if len(src) == 0:
        return V, ff, 0, np.zeros(0, np.int64)
    loops = _edge_cycles(src, dst, nv)
    walk = np.concatenate([src[lp] for lp in loops])  # p_i of every loop, loops one after another
    length = np.array([len(lp) for lp in loops], np.int64)
    first = np.r_[0, np.cumsum(length)[:-1]]
    a, b, lid = first.copy(), first + length - 1, np.arange(len(loops))
    tris, ids = [], []
    while len(a):
        keep = b - a >= 2
        a, b, lid = a[keep], b[keep], lid[keep]
        m = (a + b) // 2
        tris.append(np.stack([walk[b], walk[m], walk[a]], 1))  # reversed: the caps undo S's boundary
        ids.append(lid)
        a, b, lid = np.r_[a, m], np.r_[m, b], np.r_[lid, lid]
    C = np.concatenate(tris)
    L = np.concatenate(ids)
    o = np.argsort(L, kind="stable")
    return V, np.concatenate([ff, C[o]]), len(C), L[o]


def _edge_cycles(src: np.ndarray, dst: np.ndarray, nv: int) -> list[np.ndarray]:
    """Split a balanced set of directed edges (in-degree = out-degree everywhere)
    into closed walks; returns lists of edge indices."""
    order = np.argsort(src, kind="stable")
    first = np.searchsorted(src[order], np.arange(nv + 1))
    ptr = first[:-1].copy()
    used = np.zeros(len(src), bool)
    srcl, dstl, orderl, ptrl, usedl = src.tolist(), dst.tolist(), order.tolist(), ptr.tolist(), used.tolist()
    loops = []
    for e0 in orderl:
        if usedl[e0]:
            continue
        usedl[e0] = True
        loop = [e0]
        origin, cur = srcl[e0], dstl[e0]
        while cur != origin:
            p = ptrl[cur]
            while usedl[orderl[p]]:
                p += 1
            e = orderl[p]
            ptrl[cur] = p + 1
            usedl[e] = True
            loop.append(e)
            cur = dstl[e]
        loops.append(np.array(loop))
    return loops


def _cap_groups(caps: np.ndarray, loop: np.ndarray, size: int = 16) -> tuple[np.ndarray, ...]:
    """Cap triangles (K, 3, 3), in loop order, with their loop ids (K,), in groups of at
    most `size` consecutive triangles of one loop (neighbours in a fan: a tight bounding
    sphere): (triangles (K, 9), group starts (G + 1,), bounding spheres (G, 4), areas (G,),
    vector areas (G, 3))."""
    K_ = len(caps)
    idx = np.arange(K_)
    new_loop = np.r_[True, loop[1:] != loop[:-1]]
    loop_start = np.maximum.accumulate(np.where(new_loop, idx, 0))
    begin = new_loop | ((idx - loop_start) % size == 0)
    gstart = np.r_[np.flatnonzero(begin), K_].astype(np.int64)
    counts = np.diff(gstart)
    gc = np.add.reduceat(caps.mean(1), gstart[:-1], axis=0) / counts[:, None]
    reach = np.linalg.norm(caps - np.repeat(gc, counts, axis=0)[:, None, :], axis=2).max(1)
    grad = np.maximum.reduceat(reach, gstart[:-1]) * (1 + 1e-9) + 1e-12
    area = 0.5 * np.linalg.norm(np.cross(caps[:, 1] - caps[:, 0], caps[:, 2] - caps[:, 0]), axis=1)
    garea = np.add.reduceat(area, gstart[:-1]) * (1 + 1e-9)
    gvec = np.add.reduceat(0.5 * np.cross(caps[:, 1] - caps[:, 0], caps[:, 2] - caps[:, 0]), gstart[:-1], axis=0)
    return np.ascontiguousarray(caps.reshape(-1, 9)), gstart, np.concatenate([gc, grad[:, None]], 1), garea, gvec


def _inside_with_caps(
    n: np.ndarray, caps: np.ndarray, loop: np.ndarray, R: int, absolute: bool = False, workers: int = 1, block: int = 8, method: str = "groups", flag: np.ndarray | None = None
) -> np.ndarray:
    """inside ⟺ n − w_C > ½ (``absolute``: |n − w_C| > ½), w_C the winding number of the
    caps (K, 3, 3) of the loops `loop` (K,) (`_close` order),
    evaluated (compiled) only in blocks of `block`³ cells where the bound
    Σ_groups min(count/2, area / (4π dist²)) does not exclude |w_C| ≥ ½; in those, groups
    of caps far from the block enter as an error bar, and a cell whose decision the bar
    could change is summed over every cap (so the decision is the exact one). `flag` (R³ bool):
    the cells `sdf_kernels.caps_flag` found with the same bound and `block` (not recomputed)."""
    from spodify.encoder import sdf_kernels as K

    inside = (np.abs(n) >= 1) if absolute else (n >= 1)
    if method == "tree":
        return _inside_with_cap_tree(n, caps, inside, R, absolute=absolute, workers=workers)
    tri, gstart, gsph, garea, gvec = _cap_groups(caps, loop)
    flat_n = np.ascontiguousarray(n.reshape(-1), dtype=np.int32)  # one compiled signature for every mesh size
    flat_in = inside.reshape(-1)
    parallel = _threaded(workers, R >= 64)
    flag = np.zeros(0, bool) if flag is None else flag
    (K.caps_inside if parallel else K.caps_inside_serial)(tri, gsph, gstart, garea, gvec, flat_n, flat_in, R, min(block, R), absolute, flag)
    return inside


def _inside_with_fwn(
    n: np.ndarray, caps: np.ndarray, loop: np.ndarray, V: np.ndarray, ff: np.ndarray, R: int, absolute: bool = False, workers: int = 1, groups_below: int = 0
) -> np.ndarray:
    """`_inside_with_caps` through the fast winding number: the cells where the groups'
    bound does not exclude |w_C| ≥ ½ (`sdf_kernels.caps_flag`) take the decision of
    point-cloud-utils' fast winding number w_S of the surface (V, ff) (libigl's, Barill et al.
    2018: the reference method's sign), except those within `_FWN_MARGIN` of the threshold,
    which are summed over every cap (`sdf_kernels.caps_decide_cells`). The decision is the
    exact one wherever the fast winding number's error is below the margin (measured ≤ 4e-3,
    docs/performance.md). Fewer flagged cells than `groups_below`: the groups' kernel
    (`_inside_with_caps`) instead, cheaper than building the fast winding number's tree."""
    import point_cloud_utils as pcu

    from spodify.encoder import sdf_kernels as K

    inside = (np.abs(n) >= 1) if absolute else (n >= 1)
    tri, gstart, gsph, garea, _ = _cap_groups(caps, loop)
    parallel = _threaded(workers, R >= 64)
    flag = np.zeros(R**3, bool)
    (K.caps_flag if parallel else K.caps_flag_serial)(gsph, gstart, garea, R, min(8, R), flag)
    cells = np.flatnonzero(flag)
    _CAP_STATS.clear()
    _CAP_STATS.update(caps=len(tri), cells=len(cells), exact_cells=0, method="fwn")
    if len(cells) == 0:
        return inside
    if len(cells) < groups_below:
        _CAP_STATS.update(method="groups")
        return _inside_with_caps(n, caps, loop, R, absolute=absolute, workers=workers, flag=flag)
    g = grid_coordinates(R)
    pts = np.stack([g[cells // (R * R)], g[(cells // R) % R], g[cells % R]], 1)
    w = np.asarray(pcu.triangle_soup_fast_winding_number(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(ff, dtype=np.int64), pts), dtype=np.float64)
    x = np.abs(w) if absolute else w
    flat_in = inside.reshape(-1)
    flat_in[cells] = x > 0.5
    close = np.ascontiguousarray(cells[np.abs(x - 0.5) < _FWN_MARGIN])
    if len(close):
        flat_n = np.ascontiguousarray(n.reshape(-1), dtype=np.int32)
        (K.caps_decide_cells if parallel else K.caps_decide_cells_serial)(tri, close, flat_n, flat_in, R, absolute)
    _CAP_STATS.update(exact_cells=len(close))
    return inside


# How the caps' winding number is evaluated (docs/performance.md, "Open meshes"): "groups" (per 8³
# block and per cell, a bound over groups of 16 fan triangles, exact near, dipoles far), "tree"
# (balanced-diagonal caps in a Barnes–Hut tree, decided block by block where the tree's interval
# allows), "fwn" (the cells the groups' bound flags take pcu's fast winding number, those within
# _FWN_MARGIN of ½ the sum over every cap), or "auto": "fwn" where the groups' bound flags at least
# _FWN_MIN_CELLS_PER_FACE cells per surface face (long loops, big holes: 16× faster than the groups on
# CGAL's b9 at 64³), else the groups (a few small holes, where building the fast winding number's
# tree costs more than the cells). "groups" and "tree" give the exact decision; "fwn" the exact one
# wherever pcu's error is below the margin (the same cells on every mesh measured, tested).
_CAPS_METHOD = "auto"
_FWN_MIN_CELLS_PER_FACE = 2
_FWN_MARGIN = 0.02  # "fwn": cells with |w − ½| below this are summed exactly (pcu's error measured ≤ 4e-3)
_CAP_THETA = 0.3  # a cap-tree node enters as a dipole where (ρ + r_block) ≤ θ · (its gap)
_CAP_TINY = 1e-6  # a node whose |w| bound over a block is below this enters as that bound
_CAP_LOOSE = 1.0 / 64  # a node whose |w| bound is below this may enter as that bound (a second pass at a cell without)
_CAP_STATS: dict = {}  # the last call's counts: caps, tree nodes, cells evaluated one by one, of them summed over every cap


def _cap_tree(caps: np.ndarray) -> tuple[np.ndarray, ...]:
    """`sdf_kernels.cap_tree` of the cap triangles (K, 3, 3) in a Morton order of their centroids."""
    from spodify.encoder import sdf_kernels as K

    tri = np.ascontiguousarray(caps.reshape(-1, 9), dtype=np.float64)
    c = caps.mean(1)
    lo, span = c.min(0), np.maximum(np.ptp(c, axis=0).max(), 1e-300)
    q = np.clip(((c - lo) / span * 1023).astype(np.int64), 0, 1023)
    code = np.zeros(len(q), np.int64)
    for b in range(10):
        for a in range(3):
            code |= ((q[:, a] >> b) & 1) << (3 * b + a)
    order = np.argsort(code, kind="stable").astype(np.int64)
    return (tri,) + K.cap_tree(tri, order)


def _inside_with_cap_tree(n: np.ndarray, caps: np.ndarray, inside: np.ndarray, R: int, absolute: bool = False, workers: int = 1) -> np.ndarray:
    """`_inside_with_caps` through a tree over the caps (`sdf_kernels.caps_inside_tree`):
    blocks of cells are decided at once where the tree's interval for w_C fixes every
    cell's decision, split where it does not; single cells take the tree's value where
    its error bar cannot change the decision, else the sum over every cap (the exact
    decision, as before)."""
    from spodify.encoder import sdf_kernels as K

    tri, st, rng, kid, sph, area, vec = _cap_tree(caps)
    flat_n = np.ascontiguousarray(n.reshape(-1), dtype=np.int32)  # one compiled signature for every mesh size
    flat_in = inside.reshape(-1)
    parallel = _threaded(workers, R >= 64)
    c = (K.caps_inside_tree if parallel else K.caps_inside_tree_serial)(tri, st, rng, kid, sph, area, vec, flat_n, flat_in, R, _CAP_THETA, _CAP_TINY, _CAP_LOOSE, absolute)
    _CAP_STATS.update(caps=len(tri), nodes=len(sph), cells=int(c) & 0xFFFFFFFF, exact_cells=int(c) >> 32)
    return inside


def _orient_canonical(Pa, Pb, ia, ib, qu, qv):
    """orient2d(A, B, q) computed with a canonical endpoint order so that the two
    uses of an edge get exactly opposite values."""
    swap = ia > ib
    Pu = np.where(swap, Pb[..., 0], Pa[..., 0])
    Pv = np.where(swap, Pb[..., 1], Pa[..., 1])
    Qu = np.where(swap, Pa[..., 0], Pb[..., 0])
    Qv = np.where(swap, Pa[..., 1], Pb[..., 1])
    o = (Qu - Pu) * (qv - Pv) - (Qv - Pv) * (qu - Pu)
    return np.where(swap, -o, o)


def _crossing_count(V: np.ndarray, T: np.ndarray, R: int) -> np.ndarray:
    """Signed crossing count along +x lines through the cell centres: for a closed
    oriented chain T this is its (integer) winding number at every cell centre.
    Returns int16/int32 (R, R, R)."""
    g = grid_coordinates(R)
    tri = V[T]  # (F, 3, 3)
    uv = tri[:, :, 1:]  # project on (y, z)
    lo = np.ceil((uv.min(1) + 0.5) * R - 0.5).astype(np.int64).clip(0, R)
    hi = np.floor((uv.max(1) + 0.5) * R - 0.5).astype(np.int64).clip(-1, R - 1)
    nj = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    nk = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    cnt = nj * nk
    dtype = np.int16 if len(T) < 30000 else np.int32
    delta = np.zeros(R * R * R + R * R, dtype=dtype)  # one extra x-slice for crossings beyond the grid
    tids = np.flatnonzero(cnt > 0)
    csum = np.cumsum(cnt[tids])
    # process in chunks of pairs
    start = 0
    budget = 1 << 20
    while start < len(tids):
        stop = int(np.searchsorted(csum, (csum[start - 1] if start else 0) + budget, side="right"))
        stop = max(stop, start + 1)
        t = tids[start:stop]
        c = cnt[t]
        P = int(c.sum())
        rep = np.repeat(np.arange(len(t)), c)
        local = np.arange(P) - np.repeat(np.cumsum(c) - c, c)
        jj = lo[t, 0][rep] + local // nk[t][rep]
        kk = lo[t, 1][rep] + local % nk[t][rep]
        qu, qv = g[jj], g[kk]
        tt = t[rep]
        ids = T[tt]  # (P, 3) vertex ids
        W = uv[tt]  # (P, 3, 2)
        wn = np.zeros(P, np.int64)
        os_ = []
        for a in range(3):
            b = (a + 1) % 3
            A, B = W[:, a], W[:, b]
            o = _orient_canonical(A, B, ids[:, a], ids[:, b], qu, qv)
            up = (A[:, 1] <= qv) & (qv < B[:, 1])
            dn = (B[:, 1] <= qv) & (qv < A[:, 1])
            wn += (up & (o > 0)).astype(np.int64) - (dn & (o < 0)).astype(np.int64)
            os_.append(o)
        hit = np.flatnonzero(wn != 0)
        if len(hit):
            sgn = wn[hit].astype(np.float64)
            # barycentric weight of vertex c is the orient of the opposite edge
            w0 = np.maximum(os_[1][hit] * sgn, 0.0)
            w1 = np.maximum(os_[2][hit] * sgn, 0.0)
            w2 = np.maximum(os_[0][hit] * sgn, 0.0)
            X = tri[tt[hit], :, 0]
            ws = w0 + w1 + w2
            xs = np.where(ws > 0, (w0 * X[:, 0] + w1 * X[:, 1] + w2 * X[:, 2]) / np.where(ws > 0, ws, 1.0), X.mean(1))
            i0 = (np.floor((xs + 0.5) * R - 0.5) + 1).astype(np.int64).clip(0, R)
            flat = (i0 * R + jj[hit]) * R + kk[hit]
            np.add.at(delta, flat, (-wn[hit]).astype(dtype))
        start = stop
    n = delta[: R**3].reshape(R, R, R)
    for i in range(1, R):  # running sum along x, in place (np.cumsum along axis 0 is slow)
        n[i] += n[i - 1]
    return n


SIGN_RULES = ("repaired", "winding", "abs", "flood")


def inside_grid(
    vertices: np.ndarray,
    faces: np.ndarray,
    resolution: int,
    sign: str = "repaired",
    workers: int | None = None,
    distance: np.ndarray | None = None,
) -> np.ndarray:
    """Inside test at the R³ cell centres, bool (R, R, R); `sign` picks the rule
    (docs/encoder.md "Sign"):

    ``"repaired"`` (default): parts oriented consistently and outward
    (`repair_orientation`), then the exact generalised winding number > ½. A closed,
    consistently outward mesh is left as it is.
    ``"winding"``: the exact generalised winding number > ½ of the faces as given.
    ``"abs"``: its magnitude > ½.
    ``"flood"``: outside = cells reachable from the grid's border through cells more
    than half a voxel from the surface (6-connected); inside = the rest, the surface's
    half-voxel band included. `distance` (R, R, R): the unsigned distance grid if
    already computed."""
    if sign not in SIGN_RULES:
        raise ValueError(f"unknown sign rule {sign!r}; expected one of {SIGN_RULES}")
    v, f = _check_mesh(vertices, faces)
    R = int(resolution)
    W = _workers() if workers is None else max(1, int(workers))
    if sign == "flood":
        if distance is None:
            distance = unsigned_distance_grid(v, f, R, workers=W)
        return _flood_inside(distance)
    V, ff = _merge(v, f)
    if sign == "repaired":
        ff, _ = repair_orientation(V, ff)
    method = _CAPS_METHOD
    if method == "tree":
        V, T, ncap, _ = _close_balanced(V, ff)
    else:
        V, T, ncap = _close(V, ff)
    n = _crossing_count(V, T, R)
    absolute = sign == "abs"
    if ncap == 0:
        return (np.abs(n) >= 1) if absolute else (n >= 1)
    capT = T[len(T) - ncap :]
    if method == "tree":
        inside = (np.abs(n) >= 1) if absolute else (n >= 1)
        return _inside_with_cap_tree(n, V[capT], inside, R, absolute=absolute, workers=W)
    if method in ("fwn", "auto"):
        groups_below = _FWN_MIN_CELLS_PER_FACE * (len(T) - ncap) if method == "auto" else 0
        return _inside_with_fwn(n, V[capT], capT[:, 2], V, T[: len(T) - ncap], R, absolute=absolute, workers=W, groups_below=groups_below)
    return _inside_with_caps(n, V[capT], capT[:, 2], R, absolute=absolute, workers=W, method="groups")


def _flood_inside(distance: np.ndarray) -> np.ndarray:
    """Complement of the border-connected region of cells farther than ½ voxel from the
    surface (6-connectivity: a step between neighbours that crosses the surface passes
    a cell centre within ½ voxel of it, so the outside cannot leak through a closed one)."""
    from scipy import ndimage

    R = distance.shape[0]
    free = distance > 0.5 * (1.0 + 1e-4) / R
    label, _ = ndimage.label(free)
    border = np.unique(np.concatenate([label[[0, -1]].ravel(), label[:, [0, -1]].ravel(), label[:, :, [0, -1]].ravel()]))
    border = border[border > 0]
    return ~np.isin(label, border)
