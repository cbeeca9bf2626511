"""Compiled (numba) kernels of the fast unsigned distance grid; see `spodify.encoder.sdf`.

Arrays are flat C-order grids of R³ cells, cell centres x_i = (i + ½)/R − ½:
`D2` float64 squared distances (inf where unknown), `T` int32 closest-triangle ids
(−1 where unknown). `tab` is the (F, 34) float64 triangle table of `sdf._Frames`:
s0, s1, s2, n, m0, m1, m2, e0, e1, e2 (3 each), L (3), good.

Four distance kernels, each with a serial twin (`*_serial`) for processes that must not start
a thread pool (forked encoder workers):

* `band`: every triangle visits the cells of its bounding box grown by r, restricted
  to the slab |n·(p − s0)| ≤ r along its dominant normal axis, and keeps the exact
  point–triangle distance where it is within r and the smallest so far. Threads own
  disjoint x-slabs of the grid, so writes never race.
* `sweep`: one pass along one axis, forward or backward: every cell tries the closest
  triangle of its predecessor on that axis and keeps it if it is nearer (the exact
  distance to that triangle, never an interpolated one, so every value is an upper
  bound of the true distance that is attained by some triangle). Lines along the axis
  are independent, so threads take different lines. Cells marked `fixed` (the exact
  band) are never changed.
* `from_coarse`: every free cell tries the closest triangle of its parent cell on the
  grid of half the size (the start of each pyramid level).
* `exact_grid`: exact distances of every free cell by brute force over groups of
  spatially sorted triangles, pruned by bounding spheres (the coarsest level).

Two sign kernels: `caps_inside` (and `caps_inside_serial`) corrects the crossing-count
inside test for the caps of an open mesh (the caps' winding number where it can reach
½: exact near, dipoles with error bars far, exact everywhere the bars leave open), and
`orient_faces` orients the faces of each part consistently (breadth-first search).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_B = 8  # edge of the blocks whose change stamps let a pass skip converged regions
_JIT = dict(nogil=True, cache=True, fastmath=False, error_model="numpy")


@nb.njit(inline="always", **_JIT)
def tri_dist2(tab: np.ndarray, t: int, px: float, py: float, pz: float) -> float:
    """Squared distance from p to triangle t: z² if p projects inside, else the
    nearest of the three edge segments (degenerate triangles: good = 0, edges only)."""
    inside = tab[t, 33] > 0.5
    best = math.inf
    for e in range(3):
        sx = tab[t, 3 * e]
        sy = tab[t, 3 * e + 1]
        sz = tab[t, 3 * e + 2]
        qx = px - sx
        qy = py - sy
        qz = pz - sz
        if tab[t, 12 + 3 * e] * qx + tab[t, 13 + 3 * e] * qy + tab[t, 14 + 3 * e] * qz < 0.0:
            inside = False
        ex = tab[t, 21 + 3 * e]
        ey = tab[t, 22 + 3 * e]
        ez = tab[t, 23 + 3 * e]
        tau = ex * qx + ey * qy + ez * qz
        if tau < 0.0:
            tau = 0.0
        elif tau > tab[t, 30 + e]:
            tau = tab[t, 30 + e]
        dx = qx - tau * ex
        dy = qy - tau * ey
        dz = qz - tau * ez
        dd = dx * dx + dy * dy + dz * dz
        if dd < best:
            best = dd
    if inside:
        z = tab[t, 9] * (px - tab[t, 0]) + tab[t, 10] * (py - tab[t, 1]) + tab[t, 11] * (pz - tab[t, 2])
        return z * z
    return best


@nb.njit(inline="always", **_JIT)
def _band_slab(tab, lo, hi, R, r, D2, T, x0, x1) -> None:
    """The band of every triangle within the x-slab [x0, x1) (cell indices)."""
    h = 1.0 / R
    r2 = r * r
    F = tab.shape[0]
    RR = R * R
    for t in range(F):
        a0 = max(lo[t, 0], x0)
        a1 = min(hi[t, 0], x1 - 1)
        if a0 > a1:
            continue
        nx = tab[t, 9]
        ny = tab[t, 10]
        nz = tab[t, 11]
        # dominant normal axis w: the innermost loop, its range cut to the plane slab
        ax = abs(nx)
        ay = abs(ny)
        az = abs(nz)
        w = 2
        if ax >= ay and ax >= az:
            w = 0
        elif ay >= az:
            w = 1
        u = 1 if w == 0 else 0
        v = 1 if w == 2 else 2
        good = tab[t, 33] > 0.5
        lo_u = a0 if u == 0 else lo[t, u]
        hi_u = a1 if u == 0 else hi[t, u]
        lo_v = lo[t, v]
        hi_v = hi[t, v]
        lo_w = a0 if w == 0 else lo[t, w]
        hi_w = a1 if w == 0 else hi[t, w]
        n_u = tab[t, 9 + u]
        n_v = tab[t, 9 + v]
        n_w = tab[t, 9 + w]
        s_u = tab[t, u]
        s_v = tab[t, v]
        s_w = tab[t, w]
        su = RR if u == 0 else (R if u == 1 else 1)
        sv = RR if v == 0 else (R if v == 1 else 1)
        sw = RR if w == 0 else (R if w == 1 else 1)
        for iu in range(lo_u, hi_u + 1):
            pu = (iu + 0.5) * h - 0.5
            for iv in range(lo_v, hi_v + 1):
                pv = (iv + 0.5) * h - 0.5
                k0 = lo_w
                k1 = hi_w
                if good and abs(n_w) > 1e-3:
                    # |n_u (pu − s_u) + n_v (pv − s_v) + n_w (pw − s_w)| ≤ r
                    c = n_u * (pu - s_u) + n_v * (pv - s_v)
                    wa = s_w + (-c - r) / n_w
                    wb = s_w + (-c + r) / n_w
                    if wa > wb:
                        wa, wb = wb, wa
                    k0 = max(k0, int(math.floor((wa + 0.5) * R - 0.5)))
                    k1 = min(k1, int(math.ceil((wb + 0.5) * R - 0.5)))
                base = iu * su + iv * sv
                for iw in range(k0, k1 + 1):
                    pw = (iw + 0.5) * h - 0.5
                    if u == 0:
                        px = pu
                    elif v == 0:
                        px = pv
                    else:
                        px = pw
                    if u == 1:
                        py = pu
                    elif v == 1:
                        py = pv
                    else:
                        py = pw
                    if u == 2:
                        pz = pu
                    elif v == 2:
                        pz = pv
                    else:
                        pz = pw
                    d = tri_dist2(tab, t, px, py, pz)
                    if d <= r2:
                        idx = base + iw * sw
                        if d < D2[idx]:
                            D2[idx] = d
                            T[idx] = t


@nb.njit(parallel=True, **_JIT)
def band(tab, lo, hi, R, r, D2, T, slabs) -> None:
    """Exact squared distances within r of the surface. lo/hi (F, 3) int64: each
    triangle's cell box grown by r; slabs (S + 1,) int64 x boundaries."""
    for s in nb.prange(len(slabs) - 1):
        _band_slab(tab, lo, hi, R, r, D2, T, np.int64(slabs[s]), np.int64(slabs[s + 1]))


@nb.njit(**_JIT)
def band_serial(tab, lo, hi, R, r, D2, T, slabs) -> None:
    for s in range(len(slabs) - 1):
        _band_slab(tab, lo, hi, R, r, D2, T, slabs[s], slabs[s + 1])


@nb.njit(inline="always", **_JIT)
def _sweep_plane(tab, sph, D2, T, fixed, stamp, bstamp, P, since, tol, R, axis, forward, a) -> int:
    """One pass along `axis` over the R lines of plane a (the first other axis).

    Cells are (i, j, k) = (m, a, n) for axis 0, (a, m, n) for axes 1 and 2; the sweep
    runs over m (axes 0, 1) or n (axis 2), so n, the contiguous index, stays innermost.
    Both loops run backwards for a backward pass, so a predecessor always comes first.
    The body is written out here (not a function per cell): a call per cell with
    array arguments costs more than the work."""
    a = np.int64(a)  # prange indices are unsigned: int64 arithmetic, never float
    h = 1.0 / R
    RR = R * R
    changed = 0
    if axis == 0:
        base, sm, step = a * R, RR, RR
    elif axis == 1:
        base, sm, step = a * RR, R, R
    else:
        base, sm, step = a * RR, R, 1
    if not forward:
        step = -step
    start = 0 if forward else R - 1
    pa = (a + 0.5) * h - 0.5
    nbk = (R + _B - 1) // _B
    ba = a // _B
    for mm in range(R):
        m = mm if forward else R - 1 - mm
        if axis != 2 and m == start:
            continue
        pm = (m + 0.5) * h - 0.5
        px = pm if axis == 0 else pa
        py = pa if axis == 0 else pm
        row = base + m * sm
        bm = m // _B
        bmp = (m - 1 if forward else m + 1) // _B if axis != 2 else bm
        if axis == 0:
            brow, bprow = (bm * nbk + ba) * nbk, (bmp * nbk + ba) * nbk
        else:
            brow, bprow = (ba * nbk + bm) * nbk, (ba * nbk + bmp) * nbk
        for sg in range(nbk):
            seg = sg if forward else nbk - 1 - sg
            # skip 𝐵 cells at once where neither their block nor their predecessors'
            # block changed since this pass last ran
            if bstamp[brow + seg] <= since and bstamp[bprow + seg] <= since:
                if axis != 2:
                    continue
                prev = seg - 1 if forward else seg + 1
                if prev < 0 or prev >= nbk or bstamp[brow + prev] <= since:
                    continue
            n0 = seg * _B
            n1 = min(R, n0 + _B)
            for nn in range(n1 - n0):
                n = n0 + nn if forward else n1 - 1 - nn
                if axis == 2 and n == start:
                    continue
                idx = row + n
                if fixed[idx]:
                    continue
                pidx = idx - step
                t = T[pidx]
                if t < 0 or t == T[idx] or stamp[pidx] <= since:
                    continue  # nothing new from the predecessor since this pass last ran
                pz = (n + 0.5) * h - 0.5
                cur = D2[idx]
                signif = -1.0  # an improvement must reach below this to propagate further
                if cur < math.inf:  # |p − centre| − radius bounds the distance from below
                    cx = px - sph[t, 0]
                    cy = py - sph[t, 1]
                    cz = pz - sph[t, 2]
                    dc = math.sqrt(cur)
                    reach = dc + sph[t, 3]
                    if cx * cx + cy * cy + cz * cz >= reach * reach:
                        continue
                    signif = dc - tol
                d = tri_dist2(tab, t, px, py, pz)
                if d < cur:
                    D2[idx] = d
                    T[idx] = t
                    if signif < 0.0 or d < signif * signif:
                        stamp[idx] = P
                        bstamp[brow + seg] = P
                        changed += 1
    return changed


@nb.njit(parallel=True, **_JIT)
def sweep(tab, sph, D2, T, fixed, stamp, bstamp, P, since, tol, R, axis, forward) -> int:
    """Pass number P, forward or backward along `axis` (0, 1, 2), over the whole grid.
    sph (F, 4): a bounding sphere (centre, radius) of every triangle. stamp (R³,)
    int32: the pass that last changed each cell (set to P here); a cell only tries
    its predecessor's triangle if that changed after `since`, the previous pass in
    this axis and direction (−1: never). Returns the number of cells improved."""
    counts = np.zeros(R, np.int64)
    for a in nb.prange(R):
        counts[a] = _sweep_plane(tab, sph, D2, T, fixed, stamp, bstamp, P, since, tol, R, axis, forward, a)
    return counts.sum()


@nb.njit(**_JIT)
def sweep_serial(tab, sph, D2, T, fixed, stamp, bstamp, P, since, tol, R, axis, forward) -> int:
    total = 0
    for a in range(R):
        total += _sweep_plane(tab, sph, D2, T, fixed, stamp, bstamp, P, since, tol, R, axis, forward, a)
    return total


@nb.njit(inline="always", **_JIT)
def _from_coarse_plane(tab, Tc, Rc, D2, T, fixed, R, i) -> None:
    h = 1.0 / R
    px = (i + 0.5) * h - 0.5
    ic = min(i // 2, Rc - 1)
    for j in range(R):
        py = (j + 0.5) * h - 0.5
        jc = min(j // 2, Rc - 1)
        for k in range(R):
            idx = (i * R + j) * R + k
            if fixed[idx]:
                continue
            t = Tc[(ic * Rc + jc) * Rc + min(k // 2, Rc - 1)]
            if t < 0:
                continue
            d = tri_dist2(tab, t, px, py, (k + 0.5) * h - 0.5)
            if d < D2[idx]:
                D2[idx] = d
                T[idx] = t


@nb.njit(parallel=True, **_JIT)
def from_coarse(tab, Tc, Rc, D2, T, fixed, R) -> None:
    """Every free cell tries the closest triangle of its parent on the R/2 grid."""
    for i in nb.prange(R):
        _from_coarse_plane(tab, Tc, Rc, D2, T, fixed, R, np.int64(i))


@nb.njit(**_JIT)
def from_coarse_serial(tab, Tc, Rc, D2, T, fixed, R) -> None:
    for i in range(R):
        _from_coarse_plane(tab, Tc, Rc, D2, T, fixed, R, i)


@nb.njit(inline="always", **_JIT)
def _exact_plane(tab, sph, gsph, gstart, order, D2, T, fixed, R, i) -> None:
    h = 1.0 / R
    px = (i + 0.5) * h - 0.5
    G = gsph.shape[0]
    for j in range(R):
        py = (j + 0.5) * h - 0.5
        for k in range(R):
            idx = (i * R + j) * R + k
            if fixed[idx]:
                continue
            pz = (k + 0.5) * h - 0.5
            cur = D2[idx]
            best = T[idx]
            for g in range(G):
                cx = px - gsph[g, 0]
                cy = py - gsph[g, 1]
                cz = pz - gsph[g, 2]
                if cur < math.inf:
                    reach = math.sqrt(cur) + gsph[g, 3]
                    if cx * cx + cy * cy + cz * cz >= reach * reach:
                        continue
                for q in range(gstart[g], gstart[g + 1]):
                    t = order[q]
                    if cur < math.inf:
                        sx = px - sph[t, 0]
                        sy = py - sph[t, 1]
                        sz = pz - sph[t, 2]
                        reach = math.sqrt(cur) + sph[t, 3]
                        if sx * sx + sy * sy + sz * sz >= reach * reach:
                            continue
                    d = tri_dist2(tab, t, px, py, pz)
                    if d < cur:
                        cur = d
                        best = t
            D2[idx] = cur
            T[idx] = best


@nb.njit(parallel=True, **_JIT)
def exact_grid(tab, sph, gsph, gstart, order, D2, T, fixed, R) -> None:
    """Exact distances of every free cell by brute force over groups of spatially
    sorted triangles (order; group g = order[gstart[g]:gstart[g+1]], bounding sphere
    gsph[g]), pruned by the current upper bound D2 and the bounding spheres."""
    for i in nb.prange(R):
        _exact_plane(tab, sph, gsph, gstart, order, D2, T, fixed, R, np.int64(i))


@nb.njit(**_JIT)
def exact_grid_serial(tab, sph, gsph, gstart, order, D2, T, fixed, R) -> None:
    for i in range(R):
        _exact_plane(tab, sph, gsph, gstart, order, D2, T, fixed, R, i)


# --------------------------------------------------------------------------- #
# sign: the caps' winding number where it can change the decision
# --------------------------------------------------------------------------- #
@nb.njit(inline="always", **_JIT)
def _half_solid_angle(tri: np.ndarray, t: int, px: float, py: float, pz: float) -> float:
    """atan2 of Van Oosterom–Strackee: half the signed solid angle of triangle t
    (tri (K, 9): a, b, c) seen from p; the winding number is the sum over 2π."""
    ax = tri[t, 0] - px
    ay = tri[t, 1] - py
    az = tri[t, 2] - pz
    bx = tri[t, 3] - px
    by = tri[t, 4] - py
    bz = tri[t, 5] - pz
    cx = tri[t, 6] - px
    cy = tri[t, 7] - py
    cz = tri[t, 8] - pz
    la = math.sqrt(ax * ax + ay * ay + az * az)
    lb = math.sqrt(bx * bx + by * by + bz * bz)
    lc = math.sqrt(cx * cx + cy * cy + cz * cz)
    det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
    den = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (ax * cx + ay * cy + az * cz) * lb + (bx * cx + by * cy + bz * cz) * la
    return math.atan2(det, den)


@nb.njit(inline="always", **_JIT)
def _decide(x: float, absolute: bool) -> bool:
    return abs(x) > 0.5 if absolute else x > 0.5


@nb.njit(inline="always", **_JIT)
def _margin(x: float, absolute: bool) -> float:
    return abs(abs(x) - 0.5) if absolute else abs(x - 0.5)


@nb.njit(inline="always", **_JIT)
def _group_bound(gsph, gstart, garea, g, px, py, pz, r) -> float:
    """Bound of |w| of cap group g over the ball (p, r): count/2, or area/(4π d²) when
    the group's bounding sphere is d > 0 away (a triangle's solid angle ≤ area/d²)."""
    dx = px - gsph[g, 0]
    dy = py - gsph[g, 1]
    dz = pz - gsph[g, 2]
    d = math.sqrt(dx * dx + dy * dy + dz * dz) - gsph[g, 3] - r
    cap = 0.5 * (gstart[g + 1] - gstart[g])  # every triangle's |w| is below ½
    if d <= 0.0:
        return cap
    return min(cap, garea[g] / (4.0 * math.pi * d * d))


@nb.njit(inline="always", **_JIT)
def _group_sum(tri, gstart, g, px, py, pz) -> float:
    s = 0.0
    for t in range(gstart[g], gstart[g + 1]):
        s += _half_solid_angle(tri, t, px, py, pz)
    return s


@nb.njit(inline="always", **_JIT)
def _caps_block(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute, blk, cand) -> int:
    """One block of B³ cells: the inside decision n − w_C > ½ (or |n − w_C| > ½) where
    the caps' winding number w_C can reach ½ (else n alone decides). Per cell, a cap
    group within 3 of its radii ρ is summed exactly; a farther one enters as its dipole
    a·(c − p)/(4π|c − p|³) (a its vector area) with the error bar area·ρ/(2π(|c − p| − ρ)³)
    (the field's gradient is at most 2/|y|³); groups whose bound over the whole block
    is below 1e-4 enter as that bound only. A cell whose decision the bars could
    change is summed over every cap triangle. Returns the cells evaluated (cells whose
    own bound excludes |w_C| ≥ ½ are skipped)."""
    nbk = (R + B - 1) // B
    bi = blk // (nbk * nbk)
    bj = (blk // nbk) % nbk
    bk = blk % nbk
    h = 1.0 / R
    X = (bi * B + 0.5 * B) * h - 0.5
    Y = (bj * B + 0.5 * B) * h - 0.5
    Z = (bk * B + 0.5 * B) * h - 0.5
    rb = 0.5 * math.sqrt(3.0) * B * h
    G = gsph.shape[0]
    total = 0.0
    bar0 = 0.0
    nc = 0
    for g in range(G):
        b = _group_bound(gsph, gstart, garea, g, X, Y, Z, rb)
        total += b
        if b > 1e-4:
            cand[nc] = g
            nc += 1
        else:
            bar0 += b
    if total < 0.49:
        return 0  # |w_C| < ½ in the whole block: n alone decides
    tol = 1e-9
    inv4pi = 1.0 / (4.0 * math.pi)
    inv2pi = 1.0 / (2.0 * math.pi)
    count = 0
    for i in range(bi * B, min(R, bi * B + B)):
        px = (i + 0.5) * h - 0.5
        for j in range(bj * B, min(R, bj * B + B)):
            py = (j + 0.5) * h - 0.5
            for k in range(bk * B, min(R, bk * B + B)):
                pz = (k + 0.5) * h - 0.5
                idx = (i * R + j) * R + k
                ub = bar0
                for q in range(nc):
                    ub += _group_bound(gsph, gstart, garea, cand[q], px, py, pz, 0.0)
                if ub < 0.49:
                    continue  # |w_C| < ½ at this cell
                w = 0.0
                bar = bar0
                for q in range(nc):
                    g = cand[q]
                    dx = gsph[g, 0] - px
                    dy = gsph[g, 1] - py
                    dz = gsph[g, 2] - pz
                    D = math.sqrt(dx * dx + dy * dy + dz * dz)
                    rho = gsph[g, 3]
                    if D > 3.0 * rho:
                        w += (gvec[g, 0] * dx + gvec[g, 1] * dy + gvec[g, 2] * dz) * inv4pi / (D * D * D)
                        e = D - rho
                        bar += garea[g] * rho * inv2pi / (e * e * e)
                    else:
                        w += _group_sum(tri, gstart, g, px, py, pz) * inv2pi
                x = n[idx] - w
                if _margin(x, absolute) <= bar * (1.0 + tol) + tol:
                    s = 0.0  # the bars leave it open: every cap triangle, exactly
                    for t in range(tri.shape[0]):
                        s += _half_solid_angle(tri, t, px, py, pz)
                    x = n[idx] - s * inv2pi
                inside[idx] = _decide(x, absolute)
                count += 1
    return count


@nb.njit(parallel=True, **_JIT)
def caps_inside(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute) -> int:
    """Correct `inside` (R³ bool, n ≥ 1 or |n| ≥ 1 on entry) for the caps: tri (K, 9)
    cap triangles in groups g = tri[gstart[g]:gstart[g+1]] with bounding spheres gsph
    (G, 4), areas garea (G,) and vector areas gvec (G, 3); n (R³,) the crossing count of the closed chain."""
    nbk = (R + B - 1) // B
    counts = np.zeros(nbk**3, np.int64)
    for blk in nb.prange(nbk**3):
        cand = np.empty(gsph.shape[0], np.int64)
        counts[blk] = _caps_block(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute, np.int64(blk), cand)
    return counts.sum()


@nb.njit(**_JIT)
def caps_inside_serial(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute) -> int:
    nbk = (R + B - 1) // B
    cand = np.empty(gsph.shape[0], np.int64)
    total = 0
    for blk in range(nbk**3):
        total += _caps_block(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute, blk, cand)
    return total


@nb.njit(**_JIT)
def orient_faces(nf: int, adj_start: np.ndarray, adj_face: np.ndarray, adj_flip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Consistent orientation by breadth-first search over manifold edges.

    adj_start (F + 1,), adj_face, adj_flip: CSR lists of each face's neighbours across
    an edge used by exactly two faces, and whether the two use it in the same
    direction (then one of them must be reversed). Returns (flip (F,) bool relative to
    the first face of its component, component label (F,) int64)."""
    flip = np.zeros(nf, np.bool_)
    comp = np.full(nf, -1, np.int64)
    queue = np.empty(nf, np.int64)
    c = 0
    for s in range(nf):
        if comp[s] >= 0:
            continue
        comp[s] = c
        head = 0
        tail = 1
        queue[0] = s
        while head < tail:
            f = queue[head]
            head += 1
            for q in range(adj_start[f], adj_start[f + 1]):
                g = adj_face[q]
                if comp[g] < 0:
                    comp[g] = c
                    flip[g] = flip[f] ^ adj_flip[q]
                    queue[tail] = g
                    tail += 1
        c += 1
    return flip, comp
