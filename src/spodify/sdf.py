"""Signed distance grids, negative inside, positive outside (DESIGN §2 "Sign").

Grid convention: cell centres, x_i = (i + ½)/R − ½ for i = 0..R−1 on each axis,
array index order (x, y, z). `decode` uses the same convention.

Two methods compute the same field (`sdf_grid(..., method=...)`):

``"exact"`` (the reference): point-cloud-utils finds the closest triangle and
barycentric point of every grid point and we take |p − closest point| (its own
distance output is 0.07 % short, systematically); the sign is pcu's fast
generalised winding number thresholded at ½. Simple and slow: ~56 s and 5 GB at
256³ for a 31.7k-face mesh. (Where pcu's closest triangle is degenerate its
barycentrics are NaN; that triangle's distance is then measured here, as a segment.)

``"fast"`` (the default), in three parts:

1. *Narrow band, exact.* Every voxel within ``band`` voxels (default 2) of a
   triangle gets its exact distance: each triangle rasterises the voxels of its
   bounding box expanded by the band, restricted to the slab |n·(p − a)| ≤ band
   along its dominant normal axis, and the (voxel, triangle) pairs are evaluated
   with a branch-free point–triangle distance written as seven linear functions
   of p (plane offset, three in-plane edge normals, three edge abscissae; no
   cancellation, so float32 is accurate to ~1e-8) — then a min per voxel. The
   closest points of the band voxels are recomputed in float64.
2. *Far field, closest-point propagation.* Off the band each voxel takes the
   nearest of a set of candidate closest points (surface points, so every
   candidate distance is an upper bound of the true one). On a pyramid of grids
   R, R/2, R/4, … down to R/4 (at most 32³), the coarsest grid gets exact closest
   points (pcu's AABB query); each finer grid starts from the nearest of the 8
   surrounding coarser points' closest points (and from the band's own closest
   points where a coarse cell holds band voxels), then forward+backward sweeps
   along x, y and z let every voxel try its neighbour's closest point
   (Danielsson-style vector propagation, on offsets c − x so a candidate costs three
   operations), and on coarse grids every closest point is re-projected exactly onto
   its propagated triangle. On the finest grid the two voxel layers around the band
   first try all 26 neighbours, then 8 axis sweeps run (x, y, z, x, y, z, x, y).
   Measured error off the band: < 0.22/R on the sphere, box, plate, L-shape, chair
   and CGAL's fandisk at R = 16…256 (tests/test_sdf.py, benchmarks/encode.py); the
   spec is 1/(4R). This is an empirical bound, not a proof: propagation can in
   principle miss the closest point behind a concave focus.
3. *Sign, exact generalised winding number without evaluating it on the grid.*
   The mesh is closed algebraically: its boundary edges (edges whose directed uses
   do not cancel, after merging duplicate vertices) are chained into loops and each
   loop is capped by a fan from its centroid, C. For the closed chain S + C the
   winding number is an integer and equals a signed crossing count along grid
   lines, computed robustly (Sunday's edge rule with a canonical edge orientation
   makes shared edges and vertices count exactly once). Then w_S = n − w_C, where
   the caps' winding number w_C is evaluated exactly (solid angles) only where a
   bound says |w_C| could reach ½; elsewhere inside ⟺ n ≥ 1. For a watertight
   mesh there are no caps and no winding number is ever evaluated. Signs are those
   of the exact generalised winding number > ½ (robust to holes, several
   components, inconsistent orientation) — never ray parity on an open mesh.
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
]

BAND_VOXELS = 2.0  # exact distances within this many voxels of the surface
_COARSEST = 32  # the far-field pyramid stops at or below this resolution (exact there)
_COARSE_RATIO = 4  # … and at or below R / this
_CHUNK = 1 << 15  # (voxel, triangle) pairs per vectorised block (cache-sized)
_PASSES_FINE = 3  # sweep passes on the finest grid
_PASSES_COARSE = 2  # sweep passes on the coarser grids
_REFINE_MAX = 1 << 30  # refine closest points on their triangles on coarse grids up to this size
_SHELL_LAYERS = 2  # voxel layers around the band that relax over their 26 neighbours
_INIT_CORNERS = 8  # coarse candidates per point (8 = all corners, 4 = the nearest and its 3 face neighbours)
_PERMS = np.array([[1, 2, 0], [2, 0, 1], [0, 1, 2]])  # dominant normal axis moved last


def _workers() -> int:
    """Threads for the fast path: SPODIFY_SDF_THREADS, else OMP_NUM_THREADS, else the CPUs
    this process may use. numpy releases the GIL inside its loops, so independent slabs of
    the grid run concurrently."""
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


def _split(n: int, parts: int) -> list[tuple[int, int]]:
    parts = max(1, min(parts, n))
    b = np.linspace(0, n, parts + 1).astype(int)
    return [(int(b[i]), int(b[i + 1])) for i in range(parts) if b[i + 1] > b[i]]


def _transpose(a: np.ndarray, axes: tuple, workers: int, out: np.ndarray | None = None) -> np.ndarray:
    """np.ascontiguousarray(a.transpose(axes)) in slabs of the output's first axis, threaded."""
    if out is None:
        out = np.empty(tuple(a.shape[i] for i in axes), dtype=a.dtype)
    src = a.transpose(axes)

    def part(lo: int, hi: int) -> None:
        out[lo:hi] = src[lo:hi]

    _run([lambda lo=lo, hi=hi: part(lo, hi) for lo, hi in _split(out.shape[0], 4 * workers)], workers)
    return out


def _transpose_channels(C: np.ndarray, axes: tuple, workers: int) -> np.ndarray:
    out = np.empty((C.shape[0],) + tuple(C.shape[1 + i] for i in axes), dtype=C.dtype)
    for c in range(C.shape[0]):
        _transpose(C[c], axes, workers, out=out[c])
    return out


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
) -> np.ndarray:
    """SDF sampled at the R³ cell centres of [-0.5, 0.5]³, float32 (R, R, R).

    vertices must already be in normalised coordinates (see `normalize`).
    ``method="fast"`` (default) or ``"exact"`` (brute force through pcu, the
    reference); ``band``: voxels around the surface with exact distances (fast only);
    ``workers``: threads for the fast path (default: SPODIFY_SDF_THREADS, else
    OMP_NUM_THREADS, else all CPUs of this process).
    """
    R = int(resolution)
    if method == "exact":
        d = signed_distance(vertices, faces, grid_points(R))
        return d.reshape(R, R, R).astype(np.float32)
    if method != "fast":
        raise ValueError(f"unknown SDF method {method!r}; expected 'fast' or 'exact'")
    v, f = _check_mesh(vertices, faces)
    dist = unsigned_distance_grid(v, f, R, band=band, workers=workers)
    inside = inside_grid(v, f, R)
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


def _band(fr: _Frames, R: int, r: float, chunk: int = _CHUNK, workers: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact squared distances of every voxel within r of a triangle.

    Returns D2 (R³,) float32 (inf off the band) and, for every band voxel (ties may
    repeat a voxel), its flat index and closest triangle."""
    h = 1.0 / R
    F = len(fr.s)
    ax = np.abs(fr.n).argmax(1)
    ax[~fr.good] = 2
    perm = _PERMS[ax]
    sp = np.take_along_axis(fr.s, perm[:, None, :], 2)  # coordinates with the dominant normal axis last
    npz = np.take_along_axis(fr.n, perm, 1)
    mp = np.take_along_axis(fr.m, perm[:, None, :], 2)
    ep = np.take_along_axis(fr.e, perm[:, None, :], 2)
    lo = np.ceil((sp.min(1) - r + 0.5) * R - 0.5).astype(np.int64).clip(0, R - 1)
    hi = np.floor((sp.max(1) + r + 0.5) * R - 0.5).astype(np.int64).clip(-1, R - 1)
    nbox = hi - lo + 1
    ok = (nbox > 0).all(1)
    nzabs = np.abs(npz[:, 2])
    use_slab = fr.good & (nzabs > 0.05)
    slab = np.floor(2.0 * r / np.where(use_slab, nzabs, 1.0) * R).astype(np.int64) + 2
    slab = np.where(use_slab, np.minimum(slab, nbox[:, 2]), nbox[:, 2])
    # the seven linear functions w·p + c, evaluated relative to the box's first voxel
    W = np.empty((F, 7, 3))
    O = np.empty((F, 7, 3))
    W[:, 0], O[:, 0] = npz, sp[:, 0]
    for i in range(3):
        W[:, 1 + i], O[:, 1 + i] = mp[:, i], sp[:, i]
        W[:, 4 + i], O[:, 4 + i] = ep[:, i], sp[:, i] + 0.5 * fr.L[:, i, None] * ep[:, i]
    plo = (lo + 0.5) * h - 0.5
    c0 = np.einsum("fjk,fjk->fj", W, plo[:, None, :] - O).astype(np.float32)
    Wf = W.astype(np.float32)
    halfL = (0.5 * fr.L).astype(np.float32)
    notgood = ~fr.good
    strides = np.array([R * R, R, 1])
    M = R + 3
    full_z = slab == nbox[:, 2]  # the whole box height (no per-column window)
    gkey = (((ax * M + nbox[:, 0]) * M + nbox[:, 1]) * M + slab) * 2 + full_z
    gkey[~ok] = -1
    order = np.argsort(gkey, kind="stable")
    gk = gkey[order]
    starts = np.flatnonzero(np.r_[True, gk[1:] != gk[:-1]])
    ends = np.r_[starts[1:], len(gk)]
    r2 = np.float32(r * r)
    def group(s0: int, e0: int):
        t0 = order[s0]
        nx, ny, nz = int(nbox[t0, 0]), int(nbox[t0, 1]), int(slab[t0])
        full = nz == nbox[t0, 2]
        st = strides[perm[t0]]
        ncol = nx * ny
        per = ncol * nz
        kk, xx, yy = np.meshgrid(np.arange(nz), np.arange(nx), np.arange(ny), indexing="ij")  # pair order (k, x, y)
        Q = np.stack([xx.ravel() * h, yy.ravel() * h, kk.ravel() * h, np.ones(per)]).astype(np.float32)
        colx = np.repeat(np.arange(nx), ny)
        coly = np.tile(np.arange(ny), nx)
        kofs = (np.arange(nz) * st[2])[:, None]
        step = max(1, chunk // per)
        res = []
        for c in range(s0, e0, step):
            ids = order[c : min(e0, c + step)]
            T = len(ids)
            A = np.concatenate([Wf[ids], c0[ids, :, None]], 2).transpose(1, 0, 2).reshape(7 * T, 4)
            lin = (A @ Q).reshape(7, T, nz, ncol)
            if full:
                z0 = np.broadcast_to(lo[ids, 2][:, None], (T, ncol))
            else:  # per column, the first voxel of the slab around the plane
                Nt = npz[ids]
                cx = plo[ids, 0][:, None] + colx * h
                cy = plo[ids, 1][:, None] + coly * h
                zc = sp[ids, 0, 2][:, None] - (Nt[:, 0, None] * (cx - sp[ids, 0, 0][:, None]) + Nt[:, 1, None] * (cy - sp[ids, 0, 1][:, None])) / Nt[:, 2, None]
                z0 = np.ceil((zc - (r / np.abs(Nt[:, 2]))[:, None] + 0.5) * R - 0.5).astype(np.int64)
                z0 = np.clip(z0, lo[ids, 2][:, None], (hi[ids, 2] - nz + 1)[:, None])
                off = ((z0 - lo[ids, 2][:, None]) * h).astype(np.float32)
                lin += (Wf[ids, :, 2].T[:, :, None] * off[None])[:, :, None, :]
            d2 = np.square(lin[0])
            inpl = None
            smin = None
            for i in range(3):
                sg, tau = lin[1 + i], lin[4 + i]
                np.abs(tau, out=tau)
                tau -= halfL[ids, i][:, None, None]
                np.maximum(tau, np.float32(0), out=tau)
                np.square(tau, out=tau)
                smin = sg.copy() if smin is None else np.minimum(smin, sg, out=smin)
                np.square(sg, out=sg)
                sg += tau
                inpl = sg if inpl is None else np.minimum(inpl, sg, out=inpl)
            outside = smin < 0
            if notgood[ids].any():
                outside |= notgood[ids][:, None, None]
            inpl *= outside
            d2 += inpl
            keep = np.flatnonzero(d2.reshape(-1) <= r2)
            if len(keep) == 0:
                continue
            colbase = (lo[ids, 0][:, None] + colx) * st[0] + (lo[ids, 1][:, None] + coly) * st[1] + z0 * st[2]
            flat = (colbase[:, None, :] + kofs).reshape(-1)
            res.append((flat[keep], d2.reshape(-1)[keep], ids[keep // per]))
        return res

    jobs = []
    for s0, e0 in zip(starts, ends):
        if gk[s0] < 0:
            continue
        per = int(nbox[order[s0], 0] * nbox[order[s0], 1] * slab[order[s0]])
        step = max(1, (8 * chunk) // per)  # several chunks per job
        for c in range(s0, e0, step):
            jobs.append((c, min(e0, c + step)))
    out = _run([lambda j=j: group(*j) for j in jobs], workers)
    idx_l = [r[0] for rs in out for r in rs]
    d2_l = [r[1] for rs in out for r in rs]
    tri_l = [r[2] for rs in out for r in rs]
    D2 = np.full(R**3, np.inf, dtype=np.float32)
    if not idx_l:
        return D2, np.zeros(0, np.int64), np.zeros(0, np.int64)
    idx = np.concatenate(idx_l)
    d2 = np.concatenate(d2_l)
    tri = np.concatenate(tri_l)
    np.minimum.at(D2, idx, d2)
    win = np.flatnonzero(D2[idx] == d2)
    return D2, idx[win], tri[win]


# --------------------------------------------------------------------------- #
# far field: closest-point candidates on a pyramid, then sweeps
# --------------------------------------------------------------------------- #
def _coords32(R: int) -> np.ndarray:
    return grid_coordinates(R).astype(np.float32)


def _exact_feet(v: np.ndarray, f: np.ndarray, fr: "_Frames", R: int) -> np.ndarray:
    """Closest points and triangles (4, R, R, R) float32 (x, y, z, triangle id) of
    every cell centre, through pcu's closest triangle."""
    p = grid_points(R)
    _, fid, _ = pcu.closest_points_on_mesh(p, v, f)  # libigl's AABB query, no sign (several × faster)
    fid = np.asarray(fid, dtype=np.int64)
    foot = fr.closest_points(p, fid)  # recomputed on pcu's closest triangle: exactly on the surface
    out = np.empty((4, R, R, R), np.float32)
    out[:3] = foot.T.reshape(3, R, R, R)
    out[3] = fid.reshape(R, R, R)
    return out


def _seed(idx: np.ndarray, feet: np.ndarray, Rf: int) -> tuple[np.ndarray, np.ndarray]:
    """Per cell of the grid at Rf/2: the best of the given fine points' closest points.

    idx: flat fine indices, feet (P, 3). Returns (coarse flat indices, their feet)."""
    Rc = Rf // 2
    i, j, k = np.unravel_index(idx, (Rf, Rf, Rf))
    i, j, k = i // 2, j // 2, k // 2
    ci = (i * Rc + j) * Rc + k
    g = grid_coordinates(Rc)
    dd = ((g[i] - feet[:, 0]) ** 2 + (g[j] - feet[:, 1]) ** 2 + (g[k] - feet[:, 2]) ** 2).astype(np.float32)
    best = np.full(Rc**3, np.inf, dtype=np.float32)
    np.minimum.at(best, ci, dd)
    win = np.flatnonzero(best[ci] == dd)
    cw, first = np.unique(ci[win], return_index=True)
    return cw, feet[win[first]]


def _from_coarse(Cc: np.ndarray, R: int, nch: int | None = None, workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Every point of the R-grid takes the nearest of the closest points of the 8
    surrounding points of the R/2-grid. Cc (k, R/2, R/2, R/2) with channels x, y, z[, …]
    → D2 (R, R, R), C (nch, R, R, R)."""
    Rc = R // 2
    nch = Cc.shape[0] if nch is None else nch
    Cp = np.pad(Cc[:nch], ((0, 0), (1, 1), (1, 1), (1, 1)), mode="edge")  # Cp[:, J+1] = coarse J, clamped
    g = _coords32(R)
    D2 = np.empty((R, R, R), np.float32)
    C = np.empty((nch, R, R, R), np.float32)
    # fine index parity: even i = 2J lies between coarse J-1 and J (padded J, J+1), odd
    # i = 2J+1 between coarse J and J+1 (padded J+1, J+2): (fine slice, padded lower corner)
    cls = [(slice(0, None, 2), 0), (slice(1, None, 2), 1)]
    slab = max(1, (1 << 15) // (Rc * Rc))

    def task(sx, ox, sy, oy, sz, oz, a, b):
        gx, gy, gz = g[sx][a:b, None, None], g[sy][:, None], g[sz][None, :]
        best = bf = None
        for dx, dy, dz in _corner_list(ox, oy, oz):
            X0, Y0, Z0 = ox + dx + a, oy + dy, oz + dz
            cand = Cp[:, X0 : X0 + (b - a), Y0 : Y0 + Rc, Z0 : Z0 + Rc]
            d = np.subtract(gx, cand[0])
            np.square(d, out=d)
            u = np.subtract(gy, cand[1])
            np.square(u, out=u)
            d += u
            np.subtract(gz, cand[2], out=u)
            np.square(u, out=u)
            d += u
            if best is None:
                best, bf = d, cand.copy()
            else:
                m = np.less(d, best)
                np.copyto(best, d, where=m)
                for ch in range(nch):
                    np.copyto(bf[ch], cand[ch], where=m)
        D2[sx, sy, sz][a:b] = best
        C[:, sx, sy, sz][:, a:b] = bf

    tasks = []
    for sx, ox in cls:
        for sy, oy in cls:
            for sz, oz in cls:
                for a in range(0, Rc, slab):
                    tasks.append(lambda args=(sx, ox, sy, oy, sz, oz, a, min(Rc, a + slab)): task(*args))
    _run(tasks, workers)
    return D2, C


def _corner_list(ox: int, oy: int, oz: int) -> list[tuple[int, int, int]]:
    """The coarse corners (offsets 0/1 per axis) tried by a fine parity class, nearest first."""
    near = (1 - ox, 1 - oy, 1 - oz)  # even fine index (offset 0) is nearer the upper corner
    allc = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    allc.sort(key=lambda t: sum(t[i] != near[i] for i in range(3)))
    return allc[:_INIT_CORNERS]


def _sweep_first_axis(D2: np.ndarray, O0: np.ndarray, O1: np.ndarray, O2: np.ndarray, h: float, extra: tuple = (), workers: int = 1) -> None:
    """Threaded over independent row blocks (axis 1) of `_sweep_rows`."""
    parts = _split(D2.shape[1], workers)
    _run([lambda lo=lo, hi=hi: _sweep_rows(D2[:, lo:hi], O0[:, lo:hi], O1[:, lo:hi], O2[:, lo:hi], h, tuple(c[:, lo:hi] for c in extra)) for lo, hi in parts], workers)


def _sweep_rows(D2: np.ndarray, O0: np.ndarray, O1: np.ndarray, O2: np.ndarray, h: float, extra: tuple) -> None:
    """Forward and backward sweep along axis 0: every point tries its predecessor's
    closest point. The closest points are stored as offsets o = c − x (O0 along axis 0),
    so the predecessor's candidate costs |o − s·h·e0|² = D2 − 2·s·h·o0 + h² (3 operations
    instead of 8) and only o0 changes on the way; `extra` channels travel along."""
    R = D2.shape[0]
    t = np.empty(D2.shape[1:], np.float32)
    u = np.empty_like(t)
    m = np.empty(D2.shape[1:], bool)
    hh = np.float32(h * h)
    for ks, step in ((range(1, R), 1), (range(R - 2, -1, -1), -1)):
        sh = np.float32(step * h)
        m2 = np.float32(-2.0 * step * h)
        for k in ks:
            p = k - step
            np.multiply(O0[p], m2, out=t)
            t += D2[p]
            t += hh
            np.less(t, D2[k], out=m)
            if not m.any():
                continue
            np.copyto(D2[k], t, where=m)
            np.subtract(O0[p], sh, out=u)
            np.copyto(O0[k], u, where=m)
            np.copyto(O1[k], O1[p], where=m)
            np.copyto(O2[k], O2[p], where=m)
            for c in extra:
                np.copyto(c[k], c[p], where=m)


def _offsets(C: np.ndarray, sign: float, workers: int) -> None:
    """In place: closest points → offsets from the cell centre (sign −1) or back (+1)."""
    R = C.shape[1]
    g = _coords32(R) * np.float32(sign)

    def part(lo: int, hi: int) -> None:
        C[0, lo:hi] += g[lo:hi, None, None]
        C[1, lo:hi] += g[None, :, None]
        C[2, lo:hi] += g[None, None, :]

    _run([lambda lo=lo, hi=hi: part(lo, hi) for lo, hi in _split(R, 4 * workers)], workers)


def _sweeps(D2: np.ndarray, C: np.ndarray, passes: int = 1, need_feet: bool = True, workers: int = 1) -> tuple[np.ndarray, np.ndarray | None]:
    """About `passes` × (forward + backward sweeps along x, y and z). D2 (R,R,R),
    C (nch,R,R,R) with channels x, y, z[, extra…] (closest points, modified). Each memory
    layout sweeps its first two axes (the second through a view whose rows stay
    contiguous); layouts cycle (x,y,z) → (z,x,y) → (y,z,x) → (x,y,z) with one
    transposition each, and the sequence stops after 3·passes axis sweeps or, for
    passes ≥ 3, one early in the original layout (x, y, z, x, y, z, x, y for passes=3).
    D2 is recomputed from the offsets at the end (no drift from the recurrence).
    Returns (D2, C) in (x, y, z) layout (C None if not needed)."""
    R = D2.shape[0]
    h = 1.0 / R
    _offsets(C, -1.0, workers)
    n_sweeps = 3 * passes
    if passes >= 3:
        n_sweeps = 3 * passes - 1  # end in the original layout: saves two transpositions
    ax = (0, 1, 2)
    done = 0
    while True:
        for j in (0, 1):
            if done >= n_sweeps:
                break
            o = [ax[j]] + [a for a in ax if a != ax[j]]
            if j == 0:
                Dv, Cv = D2, C
            else:
                Dv, Cv = np.moveaxis(D2, 1, 0), np.moveaxis(C, 2, 1)
            _sweep_first_axis(Dv, Cv[o[0]], Cv[o[1]], Cv[o[2]], h, tuple(Cv[3:]), workers)
            done += 1
        if done >= n_sweeps:
            break
        D2 = _transpose(D2, (2, 0, 1), workers)
        C = _transpose_channels(C, (2, 0, 1), workers)
        ax = (ax[2], ax[0], ax[1])
    back = tuple(ax.index(a) for a in (0, 1, 2))
    if back != (0, 1, 2):
        C = _transpose_channels(C if need_feet else C[:3], back, workers)
    # exact squared distances from the offsets
    def sq(lo: int, hi: int) -> None:
        np.square(C[0, lo:hi], out=D2[lo:hi])
        D2[lo:hi] += np.square(C[1, lo:hi])
        D2[lo:hi] += np.square(C[2, lo:hi])

    if back != (0, 1, 2):
        D2 = np.empty((R, R, R), np.float32)
    _run([lambda lo=lo, hi=hi: sq(lo, hi) for lo, hi in _split(R, 4 * workers)], workers)
    if not need_feet:
        return D2, None
    _offsets(C, 1.0, workers)
    return D2, C


def _refine_on_triangles(D2: np.ndarray, C: np.ndarray, fr: "_Frames", workers: int = 1) -> None:
    """Replace every closest point by the exact closest point on its propagated
    triangle (channel 3) where that is nearer. In place."""
    R = D2.shape[0]
    g = _coords32(R)
    P = np.stack(np.meshgrid(g, g, g, indexing="ij"), 0).reshape(3, -1).T
    tri = C[3].reshape(-1).astype(np.int64)
    ft = fr.closest_points(P, tri, dtype=np.float32, workers=workers)
    dd = ((P - ft) ** 2).sum(1)
    flat = D2.reshape(-1)
    better = np.flatnonzero(dd < flat)
    flat[better] = dd[better]
    C.reshape(C.shape[0], -1)[:3, better] = ft[better].T


def _dilate(mask: np.ndarray, steps: int) -> np.ndarray:
    """Binary dilation by a 3×3×3 cube, `steps` times (separable shifted ORs)."""
    out = mask.copy()
    for _ in range(steps):
        for ax in range(3):
            src = out.copy()
            sl_a = [slice(None)] * 3
            sl_b = [slice(None)] * 3
            sl_a[ax], sl_b[ax] = slice(1, None), slice(None, -1)
            out[tuple(sl_a)] |= src[tuple(sl_b)]
            out[tuple(sl_b)] |= src[tuple(sl_a)]
    return out


_OFFS26 = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)])


def _relax_shell(D2: np.ndarray, C: np.ndarray, band_idx: np.ndarray, layers: int, workers: int = 1) -> None:
    """Voxels within `layers` (chessboard) of the band, layer by layer outwards, try
    the closest points of their 26 neighbours. In place on D2 (R,R,R), C (3,R,R,R)."""
    R = D2.shape[0]
    known = np.zeros(R**3, bool)
    known[band_idx] = True
    known = known.reshape(R, R, R)
    g = _coords32(R)
    Df = D2.reshape(-1)
    Cf = C.reshape(3, -1)
    offs = (_OFFS26[:, 0] * R + _OFFS26[:, 1]) * R + _OFFS26[:, 2]
    for _ in range(layers):
        grown = _dilate(known, 1)
        layer = np.flatnonzero((grown & ~known).reshape(-1))
        known = grown
        if len(layer) == 0:
            break
        def part(lay: np.ndarray):
            i, j, k = np.unravel_index(lay, (R, R, R))
            edge = (i == 0) | (i == R - 1) | (j == 0) | (j == R - 1) | (k == 0) | (k == R - 1)
            px, py, pz = g[i], g[j], g[k]
            best = Df[lay].copy()
            arg = np.full(len(lay), -1, np.int8)
            for o in range(26):
                nb = lay + offs[o]
                if edge.any():
                    a, b, c = _OFFS26[o]
                    nb[edge] = (np.clip(i[edge] + a, 0, R - 1) * R + np.clip(j[edge] + b, 0, R - 1)) * R + np.clip(k[edge] + c, 0, R - 1)
                d = np.square(px - Cf[0, nb])
                d += np.square(py - Cf[1, nb])
                d += np.square(pz - Cf[2, nb])
                m = d < best
                np.copyto(best, d, where=m)
                np.copyto(arg, np.int8(o), where=m)
            upd = np.flatnonzero(arg >= 0)
            src = lay[upd] + offs[arg[upd]]
            eu = edge[upd]
            if eu.any():
                oo = _OFFS26[arg[upd][eu]]
                src[eu] = (np.clip(i[upd][eu] + oo[:, 0], 0, R - 1) * R + np.clip(j[upd][eu] + oo[:, 1], 0, R - 1)) * R + np.clip(k[upd][eu] + oo[:, 2], 0, R - 1)
            return lay[upd], src, best[upd]

        res = _run([lambda lo=lo, hi=hi: part(layer[lo:hi]) for lo, hi in _split(len(layer), workers)], workers)
        vals = [Cf[:, src] for _, src, _ in res]  # read every source before any write
        for (dst, _, bd), val in zip(res, vals):
            Cf[:, dst] = val
            Df[dst] = bd


def _apply_seeds(D2: np.ndarray, C: np.ndarray, sidx: np.ndarray, sfeet: np.ndarray) -> None:
    """Where a seed (a closest point found on a finer grid) is nearer, take it."""
    R = D2.shape[0]
    g = grid_coordinates(R)
    si, sj, sk = np.unravel_index(sidx, (R, R, R))
    sd = ((g[si] - sfeet[:, 0]) ** 2 + (g[sj] - sfeet[:, 1]) ** 2 + (g[sk] - sfeet[:, 2]) ** 2).astype(np.float32)
    flat = D2.reshape(-1)
    better = sd < flat[sidx]
    flat[sidx[better]] = sd[better]
    nch = C.shape[0]
    C.reshape(nch, -1)[:, sidx[better]] = sfeet[better, :nch].T


def _pyramid(R: int, coarsest: int | None = None) -> list[int]:
    """R, R/2, … while even, down to the first size ≤ `coarsest` (default R/8 within
    [8, _COARSEST]); at least one step below R when R ≥ 16, so that small grids
    exercise the propagation too. The last size gets exact closest points."""
    if coarsest is None:
        coarsest = min(_COARSEST, max(8, R // _COARSE_RATIO))
    levels = [R]
    while levels[-1] % 2 == 0 and levels[-1] >= 16 and (levels[-1] > coarsest or len(levels) == 1):
        levels.append(levels[-1] // 2)
    return levels


def unsigned_distance_grid(vertices: np.ndarray, faces: np.ndarray, resolution: int, band: float = BAND_VOXELS, workers: int | None = None) -> np.ndarray:
    """Unsigned distance at the R³ cell centres, float32 (R, R, R): exact within
    `band` voxels of the surface, closest-point propagation elsewhere (see module doc)."""
    v, f = _check_mesh(vertices, faces)
    R = int(resolution)
    h = 1.0 / R
    W = _workers() if workers is None else max(1, int(workers))
    if R**3 < (1 << 20):  # small grids: thread hand-offs cost more than they save
        W = 1
    fr = _Frames(v, f)
    r = max(float(band), 0.5) * h * (1.0 + 1e-6)
    D2, widx, wtri = _band(fr, R, r, workers=W)
    del D2
    # exact closest points and distances of the band voxels, float64
    ii = np.unravel_index(widx, (R, R, R))
    g64 = grid_coordinates(R)
    p = np.stack([g64[ii[0]], g64[ii[1]], g64[ii[2]]], 1)
    feet = fr.closest_points(p, wtri, workers=W)
    dband = np.linalg.norm(p - feet, axis=1)
    del p, ii

    levels = _pyramid(R)
    with_tri = len(f) < (1 << 24)  # triangle ids travel as float32 channel
    # bottom-up: the band's closest points (and triangles) seed the coarser grids
    seeds = []
    sidx, sfeet, Rf = widx, np.concatenate([feet, wtri[:, None].astype(np.float64)], 1), R
    for Rc in levels[1:]:
        sidx, sfeet = _seed(sidx, sfeet, Rf)
        seeds.append((sidx, sfeet))
        Rf = Rc
    # top-down: exact closest points on the coarsest grid, then candidates + sweeps
    Cc = _exact_feet(v, f, fr, levels[-1])
    if len(levels) == 1:
        gg = _coords32(R)
        C = Cc[:3].copy()
        D2f = np.square(gg[:, None, None] - C[0]) + np.square(gg[None, :, None] - C[1]) + np.square(gg[None, None, :] - C[2])
    else:
        for li in range(len(levels) - 2, 0, -1):
            Rl = levels[li]
            D2l, Cl = _from_coarse(Cc, Rl, workers=W)
            _apply_seeds(D2l, Cl, *seeds[li - 1])
            D2l, Cl = _sweeps(D2l, Cl, passes=_PASSES_COARSE, workers=W)
            if with_tri and Rl <= _REFINE_MAX:
                _refine_on_triangles(D2l, Cl, fr, W)
            Cc = Cl
        D2f, C = _from_coarse(Cc, R, nch=3, workers=W)
    del Cc
    # the finest grid: band voxels exact, then the sweeps
    D2f.reshape(-1)[widx] = (dband * dband).astype(np.float32)
    C.reshape(3, -1)[:, widx] = feet.T
    if _SHELL_LAYERS:
        _relax_shell(D2f, C, widx, _SHELL_LAYERS, W)
    D2f, _ = _sweeps(D2f, C, passes=_PASSES_FINE, need_feet=False, workers=W)
    del C
    out = np.sqrt(D2f, out=D2f)
    out.reshape(-1)[widx] = dband
    return out


# --------------------------------------------------------------------------- #
# sign: exact generalised winding number through a closed chain
# --------------------------------------------------------------------------- #
def _closed_chain(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge duplicate vertices and close the mesh algebraically.

    Returns (V, T, ncap): vertices, triangles of S followed by `ncap` cap
    triangles such that S + caps has no boundary (every directed edge cancels).
    Each boundary loop is capped by a fan from its vertex centroid."""
    V, inv = np.unique(v, axis=0, return_inverse=True)
    ff = inv.reshape(-1)[f]
    ff = ff[(ff[:, 0] != ff[:, 1]) & (ff[:, 1] != ff[:, 2]) & (ff[:, 2] != ff[:, 0])]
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


def _solid_angle_wn(tri: np.ndarray, p: np.ndarray, chunk: int = 1 << 22) -> np.ndarray:
    """Exact generalised winding number of triangles tri (K, 3, 3) at points p (P, 3)."""
    out = np.zeros(len(p))
    step = max(1, chunk // max(1, len(tri)))
    for a in range(0, len(p), step):
        q = p[a : a + step, None, :]
        A, B, C = tri[None, :, 0] - q, tri[None, :, 1] - q, tri[None, :, 2] - q
        la, lb, lc = (np.sqrt(np.einsum("pkj,pkj->pk", X, X)) for X in (A, B, C))
        det = np.einsum("pkj,pkj->pk", A, np.cross(B, C))
        den = la * lb * lc + np.einsum("pkj,pkj->pk", A, B) * lc + np.einsum("pkj,pkj->pk", A, C) * lb + np.einsum("pkj,pkj->pk", B, C) * la
        out[a : a + step] = np.arctan2(det, den).sum(1) / (2.0 * math.pi)
    return out


def _inside_with_caps(n: np.ndarray, caps: np.ndarray, R: int, block: int = 8) -> np.ndarray:
    """inside ⟺ n − w_C > ½, with w_C (the caps' winding number) evaluated only in
    blocks where the bound Σ_t min(½, area_t / (4π dist²)) does not exclude |w_C| ≥ ½."""
    inside = n >= 1
    B = min(block, R)
    nb = -(-R // B)
    h = 1.0 / R
    cen = caps.mean(1)
    rad = np.linalg.norm(caps - cen[:, None], axis=2).max(1)
    area = 0.5 * np.linalg.norm(np.cross(caps[:, 1] - caps[:, 0], caps[:, 2] - caps[:, 0]), axis=1)
    bc = ((np.arange(nb) + 0.5) * B * h - 0.5)
    X = np.stack(np.meshgrid(bc, bc, bc, indexing="ij"), -1).reshape(-1, 3)
    rb = 0.5 * math.sqrt(3.0) * B * h
    bound = np.zeros(len(X))
    step = max(1, (1 << 22) // max(1, len(X)))
    for a in range(0, len(caps), step):
        dist = np.linalg.norm(X[:, None, :] - cen[None, a : a + step], axis=2) - rad[None, a : a + step] - rb
        with np.errstate(divide="ignore", invalid="ignore"):
            b = np.where(dist > 0, area[None, a : a + step] / (4.0 * math.pi * np.maximum(dist, 1e-300) ** 2), 0.5)
        bound += np.minimum(b, 0.5).sum(1)
    flagged = np.flatnonzero(bound >= 0.49)
    if len(flagged) == 0:
        return inside
    bi, bj, bk = np.unravel_index(flagged, (nb, nb, nb))
    off = np.stack(np.meshgrid(np.arange(B), np.arange(B), np.arange(B), indexing="ij"), -1).reshape(-1, 3)
    vox = np.concatenate([np.stack([bi, bj, bk], 1)[:, None, :] * B + off[None]], 0).reshape(-1, 3)
    vox = vox[(vox < R).all(1)]
    g = grid_coordinates(R)
    p = g[vox]
    if len(p) * len(caps) <= 3e8:
        wc = _solid_angle_wn(caps, p)
    else:  # very many holes: pcu's fast winding number of the cap soup
        cv = caps.reshape(-1, 3)
        wc = pcu.triangle_soup_fast_winding_number(cv, np.arange(len(cv)).reshape(-1, 3), p)
    sel = (vox[:, 0], vox[:, 1], vox[:, 2])
    inside[sel] = (n[sel] - wc) > 0.5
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


def inside_grid(vertices: np.ndarray, faces: np.ndarray, resolution: int) -> np.ndarray:
    """Generalised winding number > ½ at the R³ cell centres, bool (R, R, R)."""
    v, f = _check_mesh(vertices, faces)
    R = int(resolution)
    V, T, ncap = _closed_chain(v, f)
    n = _crossing_count(V, T, R)
    if ncap == 0:
        return n >= 1
    caps = V[T[len(T) - ncap :]]
    return _inside_with_caps(n, caps, R)
