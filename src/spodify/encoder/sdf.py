"""Signed distance grids, negative inside, positive outside (DESIGN §2 "Sign").

Grid convention: cell centres, x_i = (i + ½)/R − ½ for i = 0..R−1 on each axis,
array index order (x, y, z). `decode` uses the same convention.

Two methods compute the same field (`sdf_grid(..., method=...)`):

``"exact"`` (the reference): point-cloud-utils finds the closest triangle and
barycentric point of every grid point and we take |p − closest point| (its own
distance output is 0.07 % short, systematically); the sign is pcu's fast
generalised winding number thresholded at ½ (of the repaired faces under the default
rule, see 3. below). Simple and slow (docs/performance.md has its cost at 256³).
(Where pcu's closest triangle is degenerate its
barycentrics are NaN; that triangle's distance is then measured here, as a segment.)

``"fast"`` (the default), in three parts, the first two compiled with numba
(`spodify.encoder.sdf_kernels`) and threaded over slabs of the grid:

1. *Narrow band, exact.* Every voxel within ``band`` voxels (default 2) of a
   triangle gets its exact distance (float64): each triangle visits the voxels of
   its bounding box grown by the band, restricted to the slab |n·(p − a)| ≤ band
   along its dominant normal axis, and keeps the exact point–triangle distance
   where it is the smallest so far. Every voxel within the band is visited by every
   triangle within the band of it, so its value is the exact minimum.
2. *Far field, closest-triangle propagation.* Every other voxel holds a triangle
   and its exact distance to that triangle (an upper bound of the true distance,
   attained by a real triangle — never an interpolated value). The coarsest grid
   of the pyramid R, R/2, …, the finest with cells × faces ≤ 2²⁴ (but at least
   16³), is exact everywhere: brute force over Morton-sorted groups of 32
   triangles, pruned by bounding spheres (this is what resolves concave foci such
   as a sphere's centre, where no neighbour holds the right triangle). Each finer
   grid starts from the triangles of the grid of half its size (one-voxel band
   there), every triangle also seeds the voxel at its centroid, then forward and
   backward passes along x, y and z let each voxel try its neighbour's triangle,
   until nothing changes (at most 3 rounds). A voxel only
   re-tries a neighbour whose triangle changed since that pass last ran (blocks of
   8³ voxels carry change stamps, so converged regions are skipped), a bounding-
   sphere test rejects most candidates before the exact distance, and improvements
   below 0.03 voxels are kept but not propagated. Measured error off the band:
   ≤ 0.24/R on CGAL's fandisk (31.7k faces), ≤ 0.1/R on a procedural chair at
   R = 64…128, against brute force (tests/test_sdf.py, benchmarks/encode.py); the
   spec is 1/(4R). This is an empirical bound, not a proof: propagation along grid
   axes can in principle miss the closest triangle behind a concave focus.
3. *Sign (rule ``"repaired"``, the default; docs/encoder.md "Sign").* Vertices at
   identical positions are merged (a triangle soup becomes the surface it came from);
   each part connected through edges used by exactly two faces is oriented
   consistently (breadth-first) and outward (positive signed volume), which leaves
   a closed, consistently outward mesh untouched; inside is then the exact
   generalised winding number > ½, computed without evaluating it on the grid:
   the mesh is closed algebraically (its boundary edges, whose directed uses do not
   cancel, are chained into loops, each capped by a fan from its centroid, C). For
   the closed chain S + C the winding number is an integer and equals a signed
   crossing count along grid lines, computed robustly (Sunday's edge rule with a
   canonical edge orientation makes shared edges and vertices count exactly once).
   Then w_S = n − w_C: the caps' w_C only matters where a bound says |w_C| could
   reach ½ (else inside ⟺ n ≥ 1), and there (compiled, `sdf_kernels.caps_inside`)
   groups of cap triangles enter exactly when near, as dipoles with a rigorous error
   bar when far, and every cap exactly where the bars leave the decision open. For
   a watertight mesh there are no caps and no winding number is ever evaluated.
   Other rules, for measurement: ``"winding"`` (the faces as given, w > ½: drops
   inward parts), ``"abs"`` (|w| > ½), ``"flood"`` (outside = cells reachable from the
   border through cells > ½ voxel from the surface: leaks through holes). Never ray
   parity on an open mesh.
"""

from __future__ import annotations

import math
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
    v, f = _check_mesh(vertices, faces)
    dist = unsigned_distance_grid(v, f, R, band=band, workers=workers)
    inside = inside_grid(v, f, R, sign=sign, workers=workers, distance=dist)
    np.negative(dist, out=dist, where=inside)
    return dist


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
    D2, _ = _udf_level(fr, fr.table(np.float64), _spheres(fr), R, band, W, exact_at=exact_at)
    return np.sqrt(D2).astype(np.float32).reshape((int(resolution),) * 3)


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


def _udf_level(fr: "_Frames", tab: np.ndarray, sph: np.ndarray, R: int, band: float, W: int, exact_at: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """(D2 (R³,) float64, T (R³,) int32) on the R-grid: exact band, start from the
    R/2 grid (recursively) above `exact_at` (exact there), closest-triangle sweeps."""
    from spodify.encoder import sdf_kernels as K

    h = 1.0 / R
    r = max(float(band), 0.5) * h * (1.0 + 1e-6)
    parallel = W > 1 and R >= 128  # thread hand-offs cost more than they save on small grids
    if parallel:
        import numba

        numba.set_num_threads(min(W, numba.config.NUMBA_NUM_THREADS))
    Tc = None
    if R > exact_at and R % 2 == 0:  # coarser grids only seed this one: a thin band does
        _, Tc = _udf_level(fr, tab, sph, R // 2, 1.0, W, exact_at)
    lo = np.clip(np.ceil((fr.s.min(1) - r + 0.5) * R - 0.5), 0, R - 1).astype(np.int64)
    hi = np.clip(np.floor((fr.s.max(1) + r + 0.5) * R - 0.5), 0, R - 1).astype(np.int64)
    D2 = np.full(R**3, np.inf)
    T = np.full(R**3, -1, np.int32)
    slabs = np.unique(np.linspace(0, R, min(R, 8 * W) + 1).astype(np.int64))
    (K.band if parallel else K.band_serial)(tab, lo, hi, R, r, D2, T, slabs)
    fixed = np.isfinite(D2)
    coarsest = Tc is None
    if not coarsest:
        (K.from_coarse if parallel else K.from_coarse_serial)(tab, Tc, R // 2, D2, T, fixed, R)
        del Tc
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
    for _ in range(1 if coarsest else _SWEEP_CYCLES):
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


def _close(V: np.ndarray, ff: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The caps of `_closed_chain` for merged faces ff."""
    nv = len(V)
    E = np.stack([ff, np.roll(ff, -1, axis=1)], -1).reshape(-1, 2)
    lo, hi = E.min(1), E.max(1)
    sgn = np.where(E[:, 0] < E[:, 1], 1, -1)
    uk, inv2 = np.unique(lo * nv + hi, return_inverse=True)
    net = np.zeros(len(uk), np.int64)
    np.add.at(net, inv2.reshape(-1), sgn)
    nz = np.flatnonzero(net)
    if len(nz) == 0:
        return V, ff, 0
    blo, bhi, bn = uk[nz] // nv, uk[nz] % nv, net[nz]
    mult = np.abs(bn)
    src = np.repeat(np.where(bn > 0, blo, bhi), mult)
    dst = np.repeat(np.where(bn > 0, bhi, blo), mult)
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


def _edge_cycles(src: np.ndarray, dst: np.ndarray, nv: int) -> list[np.ndarray]:
    """Split a balanced set of directed edges (in-degree = out-degree everywhere)
    into closed walks; returns lists of edge indices."""
    order = np.argsort(src, kind="stable")
    first = np.searchsorted(src[order], np.arange(nv + 1))
    ptr = first[:-1].copy()
    used = np.zeros(len(src), bool)
    srcl, dstl, orderl, ptrl, usedl, endl = src.tolist(), dst.tolist(), order.tolist(), ptr.tolist(), used.tolist(), first[1:].tolist()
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


def _inside_with_caps(n: np.ndarray, caps: np.ndarray, loop: np.ndarray, R: int, absolute: bool = False, workers: int = 1, block: int = 8) -> np.ndarray:
    """inside ⟺ n − w_C > ½ (``absolute``: |n − w_C| > ½), w_C the winding number of the
    caps (K, 3, 3) of the loops `loop` (K,) (`_close` order),
    evaluated (compiled) only in blocks of `block`³ cells where the bound
    Σ_groups min(count/2, area / (4π dist²)) does not exclude |w_C| ≥ ½; in those, groups
    of caps far from the block enter as an error bar, and a cell whose decision the bar
    could change is summed over every cap (so the decision is the exact one)."""
    from spodify.encoder import sdf_kernels as K

    inside = (np.abs(n) >= 1) if absolute else (n >= 1)
    tri, gstart, gsph, garea, gvec = _cap_groups(caps, loop)
    flat_n = np.ascontiguousarray(n.reshape(-1))
    flat_in = inside.reshape(-1)
    parallel = workers > 1 and R >= 64
    if parallel:
        import numba

        numba.set_num_threads(min(workers, numba.config.NUMBA_NUM_THREADS))
    (K.caps_inside if parallel else K.caps_inside_serial)(tri, gsph, gstart, garea, gvec, flat_n, flat_in, R, min(block, R), absolute)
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
    V, T, ncap = _close(V, ff)
    n = _crossing_count(V, T, R)
    absolute = sign == "abs"
    if ncap == 0:
        return (np.abs(n) >= 1) if absolute else (n >= 1)
    capT = T[len(T) - ncap :]
    return _inside_with_caps(n, V[capT], capT[:, 2], R, absolute=absolute, workers=W)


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
