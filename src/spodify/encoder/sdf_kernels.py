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

Sign kernels: `caps_inside` (and `caps_inside_serial`) corrects the crossing-count
inside test for the caps of an open mesh (the caps' winding number where it can reach
½: exact near, dipoles with error bars far, exact everywhere the bars leave open);
`caps_flag` marks the cells where the caps can matter by the same bounds and
`caps_decide_cells` decides given cells by the sum over every cap (the fast winding
number's path, `sdf._inside_with_fwn`); `caps_inside_tree` is the tree evaluator; and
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
    has_t = T.shape[0] > 0  # (0,): distances only (the last level of the far field from points)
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
                            if has_t:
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
def _block_groups(gsph, gstart, garea, R, B, blk, cand):
    """The cap groups of block `blk` (B³ cells): (bi, bj, bk) its index, total the bound
    Σ_groups min(count/2, area/(4π d²)) over the whole block, bar0 the part of it from groups
    below 1e-4 each, and the other groups' ids in cand[:nc]."""
    nbk = (R + B - 1) // B
    bi = blk // (nbk * nbk)
    bj = (blk // nbk) % nbk
    bk = blk % nbk
    h = 1.0 / R
    X = (bi * B + 0.5 * B) * h - 0.5
    Y = (bj * B + 0.5 * B) * h - 0.5
    Z = (bk * B + 0.5 * B) * h - 0.5
    rb = 0.5 * math.sqrt(3.0) * B * h
    total = 0.0
    bar0 = 0.0
    nc = 0
    for g in range(gsph.shape[0]):
        b = _group_bound(gsph, gstart, garea, g, X, Y, Z, rb)
        total += b
        if b > 1e-4:
            cand[nc] = g
            nc += 1
        else:
            bar0 += b
    return bi, bj, bk, total, bar0, nc


@nb.njit(inline="always", **_JIT)
def _caps_block(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute, blk, cand, flag) -> int:
    """One block of B³ cells: the inside decision n − w_C > ½ (or |n − w_C| > ½) where
    the caps' winding number w_C can reach ½ (else n alone decides). Per cell, a cap
    group within 3 of its radii ρ is summed exactly; a farther one enters as its dipole
    a·(c − p)/(4π|c − p|³) (a its vector area) with the error bar area·ρ/(2π(|c − p| − ρ)³)
    (the field's gradient is at most 2/|y|³); groups whose bound over the whole block
    is below 1e-4 enter as that bound only. A cell whose decision the bars could
    change is summed over every cap triangle. Returns the cells evaluated (cells whose
    own bound excludes |w_C| ≥ ½ are skipped; with `flag` (R³ bool, `caps_flag`'s: the same
    bound, already computed) those not flagged, an empty `flag` computes the bound here)."""
    bi, bj, bk, total, bar0, nc = _block_groups(gsph, gstart, garea, R, B, blk, cand)
    if total < 0.49:
        return 0  # |w_C| < ½ in the whole block: n alone decides
    h = 1.0 / R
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
                if flag.shape[0]:
                    if not flag[idx]:
                        continue
                else:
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
def caps_inside(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute, flag) -> int:
    """Correct `inside` (R³ bool, n ≥ 1 or |n| ≥ 1 on entry) for the caps: tri (K, 9)
    cap triangles in groups g = tri[gstart[g]:gstart[g+1]] with bounding spheres gsph
    (G, 4), areas garea (G,) and vector areas gvec (G, 3); n (R³,) the crossing count of the closed chain;
    flag (R³ bool, or empty): the cells `caps_flag` found, else the bound is computed per cell."""
    nbk = (R + B - 1) // B
    counts = np.zeros(nbk**3, np.int64)
    for blk in nb.prange(nbk**3):
        cand = np.empty(gsph.shape[0], np.int64)
        counts[blk] = _caps_block(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute, np.int64(blk), cand, flag)
    return counts.sum()


@nb.njit(**_JIT)
def caps_inside_serial(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute, flag) -> int:
    nbk = (R + B - 1) // B
    cand = np.empty(gsph.shape[0], np.int64)
    total = 0
    for blk in range(nbk**3):
        total += _caps_block(tri, gsph, gstart, garea, gvec, n, inside, R, B, absolute, blk, cand, flag)
    return total


@nb.njit(inline="always", **_JIT)
def _caps_flag_block(gsph, gstart, garea, R, B, blk, cand, flag) -> int:
    """`_caps_block`'s bounds alone: flag (R³ bool) the cells of block `blk` where the groups'
    bound Σ min(count/2, area/(4π d²)) does not exclude |w_C| ≥ ½. Returns the cells flagged."""
    bi, bj, bk, total, bar0, nc = _block_groups(gsph, gstart, garea, R, B, blk, cand)
    if total < 0.49:
        return 0
    h = 1.0 / R
    count = 0
    for c in range(B * B * B):  # the block's cells in C order, those past the grid's edge skipped
        i, j, k = bi * B + c // (B * B), bj * B + (c // B) % B, bk * B + c % B
        if i >= R or j >= R or k >= R:
            continue
        ub = bar0
        for q in range(nc):
            ub += _group_bound(gsph, gstart, garea, cand[q], (i + 0.5) * h - 0.5, (j + 0.5) * h - 0.5, (k + 0.5) * h - 0.5, 0.0)
            if ub >= 0.49:
                break
        if ub >= 0.49:
            flag[(i * R + j) * R + k] = True
            count += 1
    return count


@nb.njit(parallel=True, **_JIT)
def caps_flag(gsph, gstart, garea, R, B, flag) -> int:
    """Flag (R³ bool, False on entry) every cell where the caps' winding number w_C may reach
    ½ by the groups' bound (the cells `caps_inside` evaluates). Returns their number."""
    nbk = (R + B - 1) // B
    counts = np.zeros(nbk**3, np.int64)
    for blk in nb.prange(nbk**3):
        cand = np.empty(gsph.shape[0], np.int64)
        counts[blk] = _caps_flag_block(gsph, gstart, garea, R, B, np.int64(blk), cand, flag)
    return counts.sum()


@nb.njit(**_JIT)
def caps_flag_serial(gsph, gstart, garea, R, B, flag) -> int:
    nbk = (R + B - 1) // B
    cand = np.empty(gsph.shape[0], np.int64)
    total = 0
    for blk in range(nbk**3):
        total += _caps_flag_block(gsph, gstart, garea, R, B, blk, cand, flag)
    return total


@nb.njit(inline="always", **_JIT)
def _caps_decide_cell(tri, cells, n, inside, R, absolute, c) -> None:
    idx = cells[c]
    h = 1.0 / R
    px = (idx // (R * R) + 0.5) * h - 0.5
    py = ((idx // R) % R + 0.5) * h - 0.5
    pz = (idx % R + 0.5) * h - 0.5
    s = 0.0
    for t in range(tri.shape[0]):  # every cap triangle, in `_close` order: the exact w_C
        s += _half_solid_angle(tri, t, px, py, pz)
    inside[idx] = _decide(n[idx] - s / (2.0 * math.pi), absolute)


@nb.njit(parallel=True, **_JIT)
def caps_decide_cells(tri, cells, n, inside, R, absolute) -> None:
    """The exact decision n − w_C > ½ (or |n − w_C| > ½) at the flat cell indices `cells`
    (int64), w_C summed over every cap triangle tri (K, 9); `inside` (R³ bool) written there."""
    for c in nb.prange(cells.shape[0]):
        _caps_decide_cell(tri, cells, n, inside, R, absolute, c)


@nb.njit(**_JIT)
def caps_decide_cells_serial(tri, cells, n, inside, R, absolute) -> None:
    for c in range(cells.shape[0]):
        _caps_decide_cell(tri, cells, n, inside, R, absolute, c)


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


# --------------------------------------------------------------------------- #
# sign: the caps' winding number through a tree (Barnes–Hut, dual over cell blocks)
# --------------------------------------------------------------------------- #
_CAP_LEAF = 2  # cap triangles per leaf of the cap tree
_CAP_TOP = 16  # edge of the top cell blocks (one task each)


@nb.njit(**_JIT)
def cap_tree(tri: np.ndarray, order: np.ndarray) -> tuple:
    """A binary tree over the cap triangles tri (K, 9), taken in `order` (a Morton
    order of their centroids): nodes cover contiguous ranges of that order, halved
    until ≤ `_CAP_LEAF` triangles. Returns (sorted triangles (K, 9), node ranges
    (N, 2), children (N, 2) (−1: a leaf), bounding spheres (N, 4) of the nodes'
    vertices, areas (N,), vector areas (N, 3)); node 0 is the root."""
    K = tri.shape[0]
    st = np.empty((K, 9))
    for q in range(K):
        st[q] = tri[order[q]]
    cap = 2 * K + 1  # every leaf holds at least one triangle
    rng = np.empty((cap, 2), np.int64)
    kid = np.full((cap, 2), -1, np.int64)
    sph = np.empty((cap, 4))
    area = np.empty(cap)
    vec = np.empty((cap, 3))
    rng[0, 0] = 0
    rng[0, 1] = K
    N = 1
    stack = np.empty(cap, np.int64)
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        k = stack[top]
        a = rng[k, 0]
        b = rng[k, 1]
        lo = np.full(3, math.inf)
        hi = np.full(3, -math.inf)
        A = 0.0
        vx = 0.0
        vy = 0.0
        vz = 0.0
        for q in range(a, b):
            for c in range(3):
                for d in range(3):
                    x = st[q, 3 * c + d]
                    if x < lo[d]:
                        lo[d] = x
                    if x > hi[d]:
                        hi[d] = x
            ux = st[q, 3] - st[q, 0]
            uy = st[q, 4] - st[q, 1]
            uz = st[q, 5] - st[q, 2]
            wx = st[q, 6] - st[q, 0]
            wy = st[q, 7] - st[q, 1]
            wz = st[q, 8] - st[q, 2]
            cx = 0.5 * (uy * wz - uz * wy)
            cy = 0.5 * (uz * wx - ux * wz)
            cz = 0.5 * (ux * wy - uy * wx)
            vx += cx
            vy += cy
            vz += cz
            A += math.sqrt(cx * cx + cy * cy + cz * cz)
        ox = 0.5 * (lo[0] + hi[0])
        oy = 0.5 * (lo[1] + hi[1])
        oz = 0.5 * (lo[2] + hi[2])
        rr = 0.0
        for q in range(a, b):
            for c in range(3):
                dx = st[q, 3 * c] - ox
                dy = st[q, 3 * c + 1] - oy
                dz = st[q, 3 * c + 2] - oz
                rr = max(rr, dx * dx + dy * dy + dz * dz)
        sph[k, 0] = ox
        sph[k, 1] = oy
        sph[k, 2] = oz
        sph[k, 3] = math.sqrt(rr) * (1.0 + 1e-9) + 1e-12
        area[k] = A * (1.0 + 1e-9)
        vec[k, 0] = vx
        vec[k, 1] = vy
        vec[k, 2] = vz
        if b - a > _CAP_LEAF:
            m = (a + b) // 2
            for s in range(2):
                c = N
                N += 1
                rng[c, 0] = a if s == 0 else m
                rng[c, 1] = m if s == 0 else b
                kid[k, s] = c
                stack[top] = c
                top += 1
    return st, rng[:N].copy(), kid[:N].copy(), sph[:N].copy(), area[:N].copy(), vec[:N].copy()


@nb.njit(inline="always", **_JIT)
def _leaf_sum(st, rng, k, px, py, pz) -> float:
    s = 0.0
    for t in range(rng[k, 0], rng[k, 1]):
        s += _half_solid_angle(st, t, px, py, pz)
    return s


@nb.njit(inline="always", **_JIT)
def _tree_frame(st, rng, kid, sph, area, vec, lst, off, cnt, out, px, py, pz, rb, theta, tiny, loose, work, res) -> int:
    """One cell block (ball (p, rb); rb = 0: a single cell centre) against the node
    list lst[off:off + cnt]: nodes far enough, (ρ + rb) ≤ θ (d − ρ − rb), enter as
    their dipole at p with the error bar A (ρ + rb) / (2π (d − ρ − rb)³) (the kernel's
    gradient is at most 2/|y|³ and source and target move by at most ρ + rb); nodes
    whose bound A / (4π e²) is below `tiny` enter as that bound; the others are
    opened; their leaves are summed exactly at a single cell, or handed down.
    res[0] += the approximate w, res[1] += its error bar, res[2] += the tiny bounds.
    Writes the frontier (accepted and handed-down nodes) to lst[out:]; returns its
    length, negated − 1 when a leaf was handed down (the block must be split)."""
    inv4pi = 1.0 / (4.0 * math.pi)
    inv2pi = 1.0 / (2.0 * math.pi)
    n_out = 0
    opened = False
    w = 0.0
    bar = 0.0
    tb = 0.0
    lb = 0.0
    for q in range(cnt):
        top = 0
        work[0] = lst[off + q]
        top = 1
        while top > 0:
            top -= 1
            k = work[top]
            dx = sph[k, 0] - px
            dy = sph[k, 1] - py
            dz = sph[k, 2] - pz
            D = math.sqrt(dx * dx + dy * dy + dz * dz)
            rho = sph[k, 3] + rb
            e = D - rho
            if e > 0.0:
                bnd = min(0.5 * (rng[k, 1] - rng[k, 0]), area[k] * inv4pi / (e * e))
                if bnd < tiny:
                    tb += bnd
                    continue
                if bnd < loose and lb + bnd < 8.0 * loose:  # small enough to enter as its bound alone
                    lb += bnd
                    bar += bnd
                    lst[out + n_out] = k
                    n_out += 1
                    continue
                if rho <= theta * e:
                    w += (vec[k, 0] * dx + vec[k, 1] * dy + vec[k, 2] * dz) * inv4pi / (D * D * D)
                    bar += area[k] * rho * inv2pi / (e * e * e)
                    lst[out + n_out] = k
                    n_out += 1
                    continue
            if kid[k, 0] >= 0:
                work[top] = kid[k, 0]
                work[top + 1] = kid[k, 1]
                top += 2
            elif rb == 0.0:
                w += _leaf_sum(st, rng, k, px, py, pz) * inv2pi
            else:
                lst[out + n_out] = k
                n_out += 1
                opened = True
    res[0] += w
    res[1] += bar
    res[2] += tb
    return -n_out - 1 if opened else n_out


@nb.njit(inline="always", **_JIT)
def _tree_bound(rng, kid, sph, area, lst, off, cnt, px, py, pz, rb, limit, work) -> float:
    """An upper bound of |w_C| over the ball (p, rb) from the node list lst[off:off + cnt]
    (Σ min(count/2, A / (4π e²)), nodes opened only where e ≤ 0); stops once ≥ limit."""
    inv4pi = 1.0 / (4.0 * math.pi)
    total = 0.0
    for q in range(cnt):
        work[0] = lst[off + q]
        top = 1
        while top > 0:
            top -= 1
            k = work[top]
            dx = sph[k, 0] - px
            dy = sph[k, 1] - py
            dz = sph[k, 2] - pz
            e = math.sqrt(dx * dx + dy * dy + dz * dz) - sph[k, 3] - rb
            cap = 0.5 * (rng[k, 1] - rng[k, 0])
            if e > 0.0:
                total += min(cap, area[k] * inv4pi / (e * e))
            elif kid[k, 0] >= 0:
                work[top] = kid[k, 0]
                work[top + 1] = kid[k, 1]
                top += 2
            else:
                total += cap
            if total >= limit:
                return total
    return total


@nb.njit(inline="always", **_JIT)
def _cap_cell(tri, st, rng, kid, sph, area, vec, lst, off, cnt, out, n, inside, R, i, j, k, bar0, theta, tiny, loose, absolute, work, res) -> int:
    """The decision n − w_C > ½ (or |·| > ½) at one cell, exact: the tree's
    approximation where its error bar cannot change it, else every cap triangle."""
    h = 1.0 / R
    px = (i + 0.5) * h - 0.5
    py = (j + 0.5) * h - 0.5
    pz = (k + 0.5) * h - 0.5
    idx = (i * R + j) * R + k
    if bar0 + _tree_bound(rng, kid, sph, area, lst, off, cnt, px, py, pz, 0.0, 0.49, work) < 0.49:
        return 0  # |w_C| < ½ here: n alone decides (`inside` holds that already)
    tol = 1e-9
    res[0] = 0.0
    res[1] = 0.0
    res[2] = bar0
    _tree_frame(st, rng, kid, sph, area, vec, lst, off, cnt, out, px, py, pz, 0.0, theta, tiny, loose, work, res)
    x = n[idx] - res[0]
    if _margin(x, absolute) <= (res[1] + res[2]) * (1.0 + tol) + tol and loose > 0.0:
        res[0] = 0.0  # again, no node by its bound alone and tighter dipoles
        res[1] = 0.0
        res[2] = bar0
        _tree_frame(st, rng, kid, sph, area, vec, lst, off, cnt, out, px, py, pz, 0.0, 0.25 * theta, tiny, 0.0, work, res)
        x = n[idx] - res[0]
    if _margin(x, absolute) <= (res[1] + res[2]) * (1.0 + tol) + tol:
        s = 0.0  # the bars leave it open: every cap triangle, exactly (in `_close` order)
        for t in range(tri.shape[0]):
            s += _half_solid_angle(tri, t, px, py, pz)
        x = n[idx] - s / (2.0 * math.pi)
        inside[idx] = _decide(x, absolute)
        return 1
    inside[idx] = _decide(x, absolute)
    return 0


@nb.njit(**_JIT)
def _cap_top_block(tri, st, rng, kid, sph, area, vec, n, inside, R, blk, theta, tiny, loose, absolute) -> int:
    """Depth-first over the octree of one top block of `_CAP_TOP`³ cells: a block is
    decided at once where the tree's interval for w_C fixes every cell's decision,
    else split (at 2³, cell by cell). Returns the cells evaluated one by one."""
    S = _CAP_TOP
    nbk = (R + S - 1) // S
    N = sph.shape[0]
    depth = 1
    while (1 << (depth - 1)) < S:
        depth += 1
    lst = np.empty(N * (depth + 2) + 1, np.int64)
    work = np.empty(N + 2, np.int64)
    res = np.zeros(3)
    # frames: i0, j0, k0, size, in_off, in_cnt, out_off, out_cnt, next child; bar0 per frame
    fr = np.empty((depth + 1, 9), np.int64)
    fbar = np.empty(depth + 1)
    h = 1.0 / R
    tol = 1e-9
    lst[0] = 0
    fr[0, 0] = (blk // (nbk * nbk)) * S
    fr[0, 1] = ((blk // nbk) % nbk) * S
    fr[0, 2] = (blk % nbk) * S
    fr[0, 3] = S
    fr[0, 4] = 0
    fr[0, 5] = 1
    fr[0, 8] = -1
    fbar[0] = 0.0
    top = 1
    cells = 0
    fallback = 0
    while top > 0:
        f = top - 1
        i0 = fr[f, 0]
        j0 = fr[f, 1]
        k0 = fr[f, 2]
        sz = fr[f, 3]
        i1 = min(R, i0 + sz)
        j1 = min(R, j0 + sz)
        k1 = min(R, k0 + sz)
        if fr[f, 8] == -1:
            # the block's ball: the box of its cell centres
            cx = 0.5 * (i0 + i1) * h - 0.5
            cy = 0.5 * (j0 + j1) * h - 0.5
            cz = 0.5 * (k0 + k1) * h - 0.5
            rb = 0.5 * h * math.sqrt((i1 - i0 - 1) ** 2 + (j1 - j0 - 1) ** 2 + (k1 - k0 - 1) ** 2) * (1.0 + 1e-9)
            out = fr[f, 4] + fr[f, 5]
            if fbar[f] + _tree_bound(rng, kid, sph, area, lst, fr[f, 4], fr[f, 5], cx, cy, cz, rb, 0.49, work) < 0.49:
                top -= 1  # |w_C| < ½ in the whole block: n alone decides
                continue
            res[0] = 0.0
            res[1] = 0.0
            res[2] = 0.0
            m = _tree_frame(st, rng, kid, sph, area, vec, lst, fr[f, 4], fr[f, 5], out, cx, cy, cz, rb, theta, tiny, loose, work, res)
            bar0 = fbar[f] + res[2]
            split = m < 0
            cnt = -m - 1 if split else m
            if not split:
                w = res[0]
                bar = res[1] + bar0
                open_ = 0
                for i in range(i0, i1):
                    for j in range(j0, j1):
                        for k in range(k0, k1):
                            idx = (i * R + j) * R + k
                            x = n[idx] - w
                            if absolute:  # |x| > ½ over [x − bar, x + bar], or |x| < ½ over all of it
                                if x - bar > 0.5 + tol + bar * tol or x + bar < -0.5 - tol - bar * tol:
                                    inside[idx] = True
                                elif x - bar > -0.5 + tol + bar * tol and x + bar < 0.5 - tol - bar * tol:
                                    inside[idx] = False
                                else:
                                    open_ += 1
                            else:
                                if x - bar > 0.5 + tol + bar * tol:
                                    inside[idx] = True
                                elif x + bar < 0.5 - tol - bar * tol:
                                    inside[idx] = False
                                else:
                                    open_ += 1
                split = open_ > 0
            if not split:
                top -= 1
                continue
            if sz <= 2:
                for i in range(i0, i1):
                    for j in range(j0, j1):
                        for k in range(k0, k1):
                            fallback += _cap_cell(tri, st, rng, kid, sph, area, vec, lst, out, cnt, out + cnt, n, inside, R, i, j, k, bar0, theta, tiny, loose, absolute, work, res)
                            cells += 1
                top -= 1
                continue
            fr[f, 6] = out
            fr[f, 7] = cnt
            fr[f, 8] = 0
            fbar[f] = bar0
        c = fr[f, 8]
        if c >= 8:
            top -= 1
            continue
        fr[f, 8] = c + 1
        half = sz // 2
        ci = i0 + half * (c >> 2)
        cj = j0 + half * ((c >> 1) & 1)
        ck = k0 + half * (c & 1)
        if ci >= R or cj >= R or ck >= R:
            continue
        g = top
        fr[g, 0] = ci
        fr[g, 1] = cj
        fr[g, 2] = ck
        fr[g, 3] = half
        fr[g, 4] = fr[f, 6]
        fr[g, 5] = fr[f, 7]
        fr[g, 8] = -1
        fbar[g] = fbar[f]
        top += 1
    return cells + (fallback << 32)


@nb.njit(parallel=True, **_JIT)
def caps_inside_tree(tri, st, rng, kid, sph, area, vec, n, inside, R, theta, tiny, loose, absolute) -> int:
    """Correct `inside` (R³ bool, n ≥ 1 or |n| ≥ 1 on entry) for the caps through the
    cap tree (`cap_tree`); tri (K, 9): the caps in `_close` order (the exact fallback)."""
    nbk = (R + _CAP_TOP - 1) // _CAP_TOP
    counts = np.zeros(nbk**3, np.int64)
    for blk in nb.prange(nbk**3):
        counts[blk] = _cap_top_block(tri, st, rng, kid, sph, area, vec, n, inside, R, np.int64(blk), theta, tiny, loose, absolute)
    return counts.sum()


@nb.njit(**_JIT)
def caps_inside_tree_serial(tri, st, rng, kid, sph, area, vec, n, inside, R, theta, tiny, loose, absolute) -> int:
    nbk = (R + _CAP_TOP - 1) // _CAP_TOP
    total = 0
    for blk in range(nbk**3):
        total += _cap_top_block(tri, st, rng, kid, sph, area, vec, n, inside, R, blk, theta, tiny, loose, absolute)
    return total


# --------------------------------------------------------------------------- #
# the last level of the far field from the grid of half its size (no sweeps)
# --------------------------------------------------------------------------- #
@nb.njit(inline="always", **_JIT)
def _from_coarse8_plane(tab, sph, Dc, Tc, Rc, D, T, R, skip, final, ci, cand, wide, best8, arg8, dd) -> None:
    """The fine cells 2I+1, 2I+2 along x (those of them in the grid) of `from_coarse8`: the
    fine cells {2I+1, 2I+2}³ all lie between the same 8 coarse cell centres {I, I+1}³ (clipped
    at the border), so the candidates are gathered once per 2³ fine cells."""
    h = 1.0 / R
    RcRc = Rc * Rc
    ia = max(ci, 0)
    ib = min(ci + 1, Rc - 1)
    want_t = T.shape[0] > 0
    for cj in range(-1, Rc):
        ja = max(cj, 0)
        jb = min(cj + 1, Rc - 1)
        r00 = ia * RcRc + ja * Rc
        r01 = ia * RcRc + jb * Rc
        r10 = ib * RcRc + ja * Rc
        r11 = ib * RcRc + jb * Rc
        for ck in range(-1, Rc):
            if final and skip[ci + 1, cj + 1, ck + 1]:
                continue  # interpolated afterwards (`upsample_merge`)
            ka = max(ck, 0)
            kb = min(ck + 1, Rc - 1)
            cand[0] = r00 + ka
            cand[1] = r00 + kb
            cand[2] = r01 + ka
            cand[3] = r01 + kb
            cand[4] = r10 + ka
            cand[5] = r10 + kb
            cand[6] = r11 + ka
            cand[7] = r11 + kb
            t0 = Tc[cand[0]]
            uniform = True
            for c in range(1, 8):
                if Tc[cand[c]] != t0:
                    uniform = False
            nc = 1
            if not uniform:  # the distinct triangles, nearest corner first
                for c in range(8):
                    cand[8 + c] = Tc[cand[c]]
                nc = 0
                for c in range(8):
                    t = cand[8 + c]
                    if t < 0:
                        continue
                    seen = False
                    for q in range(nc):
                        if cand[16 + q] == t:
                            seen = True
                    if not seen:
                        cand[16 + nc] = t
                        nc += 1
                if nc >= wide:  # many triangles compete (a concave focus): the 4³ coarse cells around
                    for a in range(max(ci - 1, 0), min(ci + 3, Rc)):
                        for b in range(max(cj - 1, 0), min(cj + 3, Rc)):
                            for e in range(max(ck - 1, 0), min(ck + 3, Rc)):
                                t = Tc[(a * Rc + b) * Rc + e]
                                seen = t < 0
                                for q in range(nc):
                                    if cand[16 + q] == t:
                                        seen = True
                                if not seen and nc < 64:
                                    cand[16 + nc] = t
                                    nc += 1
            if uniform:
                cand[16] = t0
            # the 2³ fine cells: exact squared distances to every candidate, 8 cells at a time
            x0 = (2 * ci + 1.5) * h - 0.5
            y0 = (2 * cj + 1.5) * h - 0.5
            z0 = (2 * ck + 1.5) * h - 0.5
            for q in range(8):
                best8[q] = math.inf
                arg8[q] = -1
            bound = math.inf  # the largest of the 8 best distances so far
            for qq in range(nc):
                t = cand[16 + qq]
                if t < 0:
                    continue
                if bound < math.inf:  # the block's ball (centre, √3 h / 2) against the triangle's sphere
                    cx = x0 + 0.5 * h - sph[t, 0]
                    cy = y0 + 0.5 * h - sph[t, 1]
                    cz = z0 + 0.5 * h - sph[t, 2]
                    reach = math.sqrt(bound) + sph[t, 3] + 0.8660254037844387 * h
                    if cx * cx + cy * cy + cz * cz >= reach * reach:
                        continue
                _tri_dist2_block(tab, t, x0, y0, z0, h, best8, arg8, dd)
                bound = 0.0
                for q in range(8):
                    bound = max(bound, best8[q])
            for q in range(8):
                i = 2 * ci + 1 + (q >> 2)
                j = 2 * cj + 1 + ((q >> 1) & 1)
                k = 2 * ck + 1 + (q & 1)
                if i < 0 or i >= R or j < 0 or j >= R or k < 0 or k >= R:
                    continue
                idx = (i * R + j) * R + k
                if D[idx] < math.inf:  # the exact band
                    continue
                D[idx] = best8[q]
                if want_t:
                    T[idx] = arg8[q]


@nb.njit(**_JIT)
def _tri_dist2_block(tab, t, x0, y0, z0, h, best8, arg8, dd) -> None:
    """`tri_dist2` of triangle t at the 8 cell centres (x0 + a h, y0 + b h, z0 + c h), a, b, c ∈
    {0, 1} (index 4a + 2b + c), branch-free so that the loop over the 8 vectorises (it does,
    AVX2, measured: 1.2–1.4× the per-cell `tri_dist2`). Strict IEEE like every kernel here: with
    fastmath ``contract``/``reassoc`` its results depended on whether the process compiled it or
    loaded it from numba's cache (tests/test_sdf.py), for no measurable speed (256³ encode_mesh
    0.484 against 0.494 s); keeps the smaller in best8 and t in arg8 where it is smaller; dd (8,)
    scratch."""
    s0x = tab[t, 0]
    s0y = tab[t, 1]
    s0z = tab[t, 2]
    s1x = tab[t, 3]
    s1y = tab[t, 4]
    s1z = tab[t, 5]
    s2x = tab[t, 6]
    s2y = tab[t, 7]
    s2z = tab[t, 8]
    nx = tab[t, 9]
    ny = tab[t, 10]
    nz = tab[t, 11]
    m0x = tab[t, 12]
    m0y = tab[t, 13]
    m0z = tab[t, 14]
    m1x = tab[t, 15]
    m1y = tab[t, 16]
    m1z = tab[t, 17]
    m2x = tab[t, 18]
    m2y = tab[t, 19]
    m2z = tab[t, 20]
    e0x = tab[t, 21]
    e0y = tab[t, 22]
    e0z = tab[t, 23]
    e1x = tab[t, 24]
    e1y = tab[t, 25]
    e1z = tab[t, 26]
    e2x = tab[t, 27]
    e2y = tab[t, 28]
    e2z = tab[t, 29]
    L0 = tab[t, 30]
    L1 = tab[t, 31]
    L2 = tab[t, 32]
    good = 1.0 if tab[t, 33] > 0.5 else 0.0
    for q in range(8):
        px = x0 + h * np.float64(q >> 2)
        py = y0 + h * np.float64((q >> 1) & 1)
        pz = z0 + h * np.float64(q & 1)
        # edge 0 (ins: the product of the three in-plane tests, as 0/1 floats)
        qx = px - s0x
        qy = py - s0y
        qz = pz - s0z
        ins = good * (1.0 if m0x * qx + m0y * qy + m0z * qz >= 0.0 else 0.0)
        tau = e0x * qx + e0y * qy + e0z * qz
        tau = 0.0 if tau < 0.0 else (L0 if tau > L0 else tau)
        dx = qx - tau * e0x
        dy = qy - tau * e0y
        dz = qz - tau * e0z
        best = dx * dx + dy * dy + dz * dz
        z = nx * qx + ny * qy + nz * qz
        # edge 1
        qx = px - s1x
        qy = py - s1y
        qz = pz - s1z
        ins = ins * (1.0 if m1x * qx + m1y * qy + m1z * qz >= 0.0 else 0.0)
        tau = e1x * qx + e1y * qy + e1z * qz
        tau = 0.0 if tau < 0.0 else (L1 if tau > L1 else tau)
        dx = qx - tau * e1x
        dy = qy - tau * e1y
        dz = qz - tau * e1z
        b = dx * dx + dy * dy + dz * dz
        best = b if b < best else best
        # edge 2
        qx = px - s2x
        qy = py - s2y
        qz = pz - s2z
        ins = ins * (1.0 if m2x * qx + m2y * qy + m2z * qz >= 0.0 else 0.0)
        tau = e2x * qx + e2y * qy + e2z * qz
        tau = 0.0 if tau < 0.0 else (L2 if tau > L2 else tau)
        dx = qx - tau * e2x
        dy = qy - tau * e2y
        dz = qz - tau * e2z
        b = dx * dx + dy * dy + dz * dz
        best = b if b < best else best
        dd[q] = z * z if ins > 0.5 else best
    for q in range(8):
        if dd[q] < best8[q]:
            best8[q] = dd[q]
            arg8[q] = t


@nb.njit(**_JIT)
def from_coarse8_serial(tab, sph, Dc, Tc, Rc, D, T, R, skip, final, wide) -> None:
    """A pyramid level from the grid of half its size (distances Dc, triangles Tc), without
    sweeps. On entry D (R³,) holds the exact band's squared distances (inf elsewhere) and T its
    triangles; every other cell gets the exact squared distance to the nearest of the distinct
    triangles of the 8 coarse cells around it (and of the 4³ around where ≥ `wide` compete: a
    concave focus), T its triangle ((0,): not wanted). `final` (the last level): the blocks
    marked in `skip` (`interpolated_blocks`) are left at inf for `upsample_merge`, which
    interpolates Dc there.
    Below the last level nothing is interpolated (the error would double at each level) and
    closest-triangle sweeps follow (`sweep`)."""
    cand = np.empty(80, np.int64)
    best8 = np.empty(8)
    arg8 = np.empty(8, np.int32)
    dd = np.empty(8)
    for ci in range(-1, Rc):
        _from_coarse8_plane(tab, sph, Dc, Tc, Rc, D, T, R, skip, final, ci, cand, wide, best8, arg8, dd)


@nb.njit(parallel=True, **_JIT)
def from_coarse8(tab, sph, Dc, Tc, Rc, D, T, R, skip, final, wide) -> None:
    for ci in nb.prange(Rc + 1):
        c = np.int64(ci) - 1
        _from_coarse8_plane(tab, sph, Dc, Tc, Rc, D, T, R, skip, final, c, np.empty(80, np.int64), wide, np.empty(8), np.empty(8, np.int32), np.empty(8))


@nb.njit(**_JIT)
def upsample_last(X, Y) -> None:
    """Linear ×2 upsampling along the last axis, cell centre to cell centre: X (A, Rc) → Y (A, 2 Rc);
    fine 2I+1 and 2I+2 lie ¼ and ¾ of the way from coarse I to I + 1; the two border cells take
    the border value (never used where it matters: `from_coarse8` computes the border cells)."""
    A, Rc = X.shape
    for a in range(A):
        Y[a, 0] = X[a, 0]
        for q in range(Rc - 1):
            Y[a, 2 * q + 1] = np.float32(0.75) * X[a, q] + np.float32(0.25) * X[a, q + 1]
            Y[a, 2 * q + 2] = np.float32(0.25) * X[a, q] + np.float32(0.75) * X[a, q + 1]
        Y[a, 2 * Rc - 1] = X[a, Rc - 1]


@nb.njit(**_JIT)
def upsample_mid(X, Y) -> None:
    """`upsample_last` along the middle axis: X (A, Rc, B) → Y (A, 2 Rc, B), rows of B at a time."""
    A, Rc, B = X.shape
    for a in range(A):
        for b in range(B):
            Y[a, 0, b] = X[a, 0, b]
            Y[a, 2 * Rc - 1, b] = X[a, Rc - 1, b]
        for q in range(Rc - 1):
            for b in range(B):
                Y[a, 2 * q + 1, b] = np.float32(0.75) * X[a, q, b] + np.float32(0.25) * X[a, q + 1, b]
                Y[a, 2 * q + 2, b] = np.float32(0.25) * X[a, q, b] + np.float32(0.75) * X[a, q + 1, b]


@nb.njit(**_JIT)
def upsample_merge(X, D) -> None:
    """The last axis of the trilinear upsampling, merged: X (Rc, B) (the coarse distances
    already upsampled along the other two axes), D (2 Rc, B) squared distances (inf: to be
    interpolated) → D = √D where finite, else the interpolation."""
    Rc, B = X.shape
    for q in range(-1, Rc):
        qa = max(q, 0)
        qb = min(q + 1, Rc - 1)
        for f in range(2):
            i = 2 * q + 1 + f
            if i < 0 or i >= 2 * Rc:
                continue
            wa = np.float32(0.75) if f == 0 else np.float32(0.25)
            if qa == qb:
                wa = np.float32(1.0)
            wb = np.float32(1.0) - wa
            for b in range(B):
                d = D[i, b]
                D[i, b] = math.sqrt(d) if d < math.inf else wa * X[qa, b] + wb * X[qb, b]


@nb.njit(**_JIT)
def interpolated_blocks(Dc, Tc, far, skip) -> None:
    """skip (Rc + 1)³ bool, block (I, J, K) at [I + 1, J + 1, K + 1]: the 8 coarse cells {I, I+1}³
    (Dc, Tc (Rc, Rc, Rc)) share one triangle t and all lie ≥ `far` from the surface (interior
    blocks only). There the last level interpolates: d_t is convex, so the trilinear
    interpolation bounds d_t from above, within (3/8) h² tr ∇²d_t ≤ 0.75 h²/d of it (h the fine
    spacing). Branch-free along K, so the inner loop vectorises."""
    Rc = Tc.shape[0]
    skip[:] = False
    for i in range(Rc - 1):
        for j in range(Rc - 1):
            for k in range(Rc - 1):
                t = Tc[i, j, k]
                u = (Tc[i, j, k + 1] == t) & (Tc[i, j + 1, k] == t) & (Tc[i, j + 1, k + 1] == t)
                u = u & (Tc[i + 1, j, k] == t) & (Tc[i + 1, j, k + 1] == t) & (Tc[i + 1, j + 1, k] == t) & (Tc[i + 1, j + 1, k + 1] == t)
                f = (Dc[i, j, k] >= far) & (Dc[i, j, k + 1] >= far) & (Dc[i, j + 1, k] >= far) & (Dc[i, j + 1, k + 1] >= far)
                f = f & (Dc[i + 1, j, k] >= far) & (Dc[i + 1, j, k + 1] >= far) & (Dc[i + 1, j + 1, k] >= far) & (Dc[i + 1, j + 1, k + 1] >= far)
                skip[i + 1, j + 1, k + 1] = u & f
