"""Compiled (numba) kernels of the exact nearest-neighbour Chamfer engine; see
:mod:`spodify.metrics.chamfer` (which also bounds the float32 rounding error).

Index of one cloud (built once, reused for every pair it is in): its ``P`` points split
by balanced k-d splits (median along the longest side of each node's bounding box,
counts ``n // 2`` and ``n - n // 2``, so every cloud of ``P`` points has the same leaf
boundaries ``starts``) into ``L = 2**depth`` leaves of at most ``S = 16`` points, stored
as ``pts (3, L S)`` in the input dtype, leaf ``l`` in slots ``[l S, l S + S)`` (a leaf of
fewer points repeats its first point in the spare slots; padding never enters a mean),
and the tight boxes of all nodes, ``node (6, 2L)`` in the same dtype (min / max of stored
coordinates, so exact), rows ``xlo, ylo, zlo, xhi, yhi, zhi`` in heap order (root 1,
children of ``k`` at ``2k``, ``2k + 1``, leaf ``l`` at ``L + l``).

One pair (A, B) is two directions; A -> B, for every leaf i of A (``ba`` the current
minima of its points, ``bound`` their maximum):

1. seed: the leaf of B reached by descending B's tree towards the nearer box centre
   (branch-free) gives every point a first minimum and ``bound`` a finite value;
2. the squared box gap from leaf i to every leaf box of B, and in the same vectorised
   loop a bitmask (64 leaves per int64 word) of the leaves whose gap is below ``bound``;
3. candidates: the set bits, lowest first (count-trailing-zeros), the seed's word first;
4. for each candidate still below the (shrinking) ``bound``: the gap from each of the
   16 points to the leaf's box is compared with that point's own minimum, and only if
   some point could improve is the 16 x 16 block of distances computed; the block
   returns the new ``bound``.

Exactness: a skipped leaf's box is at least ``g`` (leaf gap, or a point's own gap) from
the points it was skipped for, and ``g`` is not below their minima. Gaps are computed in
the points' dtype with the same operations in the same order as a distance
(``(t_x^2 + t_y^2) + t_z^2`` with ``t_c = max(lo_c - a_c, a_c - hi_c, 0)``); for a point b
in the box ``|a_c - b_c| >= t_c`` exactly, and IEEE rounding is monotone, so every
*computed* distance to the box is ``>=`` the computed gap: no skipped candidate could
have lowered a computed minimum, and the minima equal brute force in the same
arithmetic bit for bit (tests/test_chamfer_engine.py checks it). The seed and the order
of the candidates change which blocks are computed, never a minimum.

Code generation (measured; docs/performance.md): the block loop (16 x 16 distances, no
branch, no store in the inner loop, leaf views so that indices need no wraparound
checks) is the form LLVM vectorises; a store or a branch per point in it made it several
times slower, as did 8-point blocks (their fully unrolled loops stay scalar). The entry
points ask LLVM for 512-bit vectors (:func:`_wide_vectors`): one register holds a leaf's
16 float32 coordinates, which LLVM's default 256-bit preference on AVX-512 CPUs split
in two. Small reductions are written so that they vectorise: the per-point test ORs
32-bit flags, the bound is a tree of ``llvm.maxnum`` (``max`` stayed a serial chain of
scalar instructions), the candidates are bits, not a scalar compaction loop.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

# nnan/ninf/nsz let LLVM vectorise the min reductions (inputs are checked finite);
# no reassociation, so sums are summed in order.
_JIT = dict(nogil=True, cache=True, error_model="numpy", fastmath={"nnan", "ninf", "nsz"})
S = 16  # slots per leaf: a compile-time trip count, so the distance loops are unrolled and vectorised


@intrinsic
def _wide_vectors(typingctx):
    """Ask LLVM to vectorise the calling function with 512-bit registers where the CPU
    has them (``"prefer-vector-width"="512"``). LLVM's tuning for AVX-512 Intel CPUs
    prefers 256-bit vectors (a clock-frequency heuristic of the first AVX-512
    generations), which leaves half of every register unused in the 16-lane loops here.
    Only the instruction selection changes: the operations, their order and their IEEE
    rounding are the same, so the results are bit for bit those of the 256-bit code. On a
    CPU without AVX-512 the attribute is a no-op. llvmlite's attribute set accepts only
    the attributes it knows, so the string attribute is added through ``set.add``; if that
    ever fails the function is compiled with LLVM's default width."""

    def codegen(context, builder, sig, args):
        try:
            set.add(builder.function.attributes, '"prefer-vector-width"="512"')
        except Exception:  # pragma: no cover - an llvmlite without a set-based attribute list
            pass
        return context.get_dummy_value()

    return types.none(), codegen


def leaf_starts(p: int, leaf_size: int) -> np.ndarray:
    """Leaf boundaries ``(L + 1,)`` int64 of a cloud of ``p`` points: balanced splits
    (``n // 2``, ``n - n // 2``) until every leaf holds at most ``leaf_size`` points."""
    if p < 1 or leaf_size < 1:
        raise ValueError(f"need p >= 1 and leaf_size >= 1, got {p}, {leaf_size}")
    segs = [(0, p)]
    while max(e - s for s, e in segs) > leaf_size:
        segs = [part for s, e in segs for part in ((s, s + (e - s) // 2), (s + (e - s) // 2, e))]
    return np.array([s for s, _ in segs] + [p], dtype=np.int64)


@intrinsic
def _ctz(typingctx, x):
    """Index of the lowest set bit of a non-zero int64 (llvm.cttz)."""
    if not (isinstance(x, types.Integer) and x.bitwidth == 64):
        return None

    def codegen(context, builder, sig, args):
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 0))

    return x(x), codegen


@intrinsic
def _fmax(typingctx, a, b):
    """max of two floats as llvm.maxnum, which LLVM's SLP pass vectorises (the select
    that ``max`` lowers to stayed a chain of scalar ``vmaxss``). No NaN reaches it."""
    if not (isinstance(a, types.Float) and a == b):
        return None

    def codegen(context, builder, sig, args):
        fn = builder.module.declare_intrinsic("llvm.maxnum", [args[0].type], fnty=ir.FunctionType(args[0].type, [args[0].type] * 2))
        return builder.call(fn, args)

    return a(a, b), codegen


@nb.njit(**_JIT)
def _build_one(x, starts, pts, node) -> None:
    """One cloud ``x (P, 3)`` -> ``pts (3, L S)`` leaf slots, ``node (6, 2L)`` boxes
    (both in x's dtype)."""
    p = x.shape[0]
    perm = np.arange(p)
    L = starts.shape[0] - 1
    width = L  # leaves per node at the current level
    while width > 1:
        for nd in range(0, L, width):
            s = starts[nd]
            e = starts[nd + width]
            lo0 = lo1 = lo2 = math.inf
            hi0 = hi1 = hi2 = -math.inf
            for k in range(s, e):
                q = perm[k]
                lo0 = min(lo0, x[q, 0]); hi0 = max(hi0, x[q, 0])
                lo1 = min(lo1, x[q, 1]); hi1 = max(hi1, x[q, 1])
                lo2 = min(lo2, x[q, 2]); hi2 = max(hi2, x[q, 2])
            ax = 0
            if hi1 - lo1 > hi0 - lo0:
                ax = 1
            if hi2 - lo2 > max(hi0 - lo0, hi1 - lo1):
                ax = 2
            seg = perm[s:e].copy()
            key = np.empty(e - s)
            for k in range(e - s):
                key[k] = x[seg[k], ax]
            order = np.argsort(key, kind="mergesort")
            for k in range(e - s):
                perm[s + k] = seg[order[k]]
        width //= 2
    for leaf in range(L):
        s0 = starts[leaf]
        cnt = starts[leaf + 1] - s0
        for t in range(S):  # slots past the leaf's points repeat its first point
            q = perm[s0 + t] if t < cnt else perm[s0]
            for c in range(3):
                pts[c, leaf * S + t] = x[q, c]
    for leaf in range(L):
        for c in range(3):
            lo = math.inf
            hi = -math.inf
            for k in range(leaf * S, leaf * S + S):
                v = np.float64(pts[c, k])
                lo = min(lo, v)
                hi = max(hi, v)
            node[c, L + leaf] = lo
            node[3 + c, L + leaf] = hi
    for c in range(6):
        node[c, 0] = 0.0
    for k in range(L - 1, 0, -1):
        for c in range(3):
            node[c, k] = min(node[c, 2 * k], node[c, 2 * k + 1])
            node[3 + c, k] = max(node[3 + c, 2 * k], node[3 + c, 2 * k + 1])


@nb.njit(**_JIT)
def build_index(X, starts, pts, node) -> None:
    """Clouds ``X (N, P, 3)`` -> leaf slots ``pts (N, 3, L S)`` and node boxes
    ``node (N, 6, 2L)``, both in X's dtype."""
    for n in range(X.shape[0]):
        _build_one(X[n], starts, pts[n], node[n])


@nb.njit(inline="always", **_JIT)
def _max16(v) -> float:
    """max of v[0:16] as a tree of llvm.maxnum: 4 dependent steps where ``max`` in a
    loop compiled to a serial chain of 15."""
    a0 = _fmax(v[0], v[8])
    a1 = _fmax(v[1], v[9])
    a2 = _fmax(v[2], v[10])
    a3 = _fmax(v[3], v[11])
    a4 = _fmax(v[4], v[12])
    a5 = _fmax(v[5], v[13])
    a6 = _fmax(v[6], v[14])
    a7 = _fmax(v[7], v[15])
    b0 = _fmax(a0, a4)
    b1 = _fmax(a1, a5)
    b2 = _fmax(a2, a6)
    b3 = _fmax(a3, a7)
    return _fmax(_fmax(b0, b2), _fmax(b1, b3))


@nb.njit(inline="always", **_JIT)
def _rows(ap, bp, i, j, ba) -> float:
    """Lower ``ba`` of the S points of A's leaf i by their distances to the S points of
    B's leaf j (S * S distances). Written so that LLVM vectorises the loop over A's
    points (16 lanes of float32 with :func:`_wide_vectors`): leaf views (indices from
    ``range(S)`` need no wraparound checks), no branch in the loop, and the inner loop
    only loads and reduces. Returns the leaf's new bound, the largest of its minima."""
    bx = bp[0, j * S : j * S + S]
    by = bp[1, j * S : j * S + S]
    bz = bp[2, j * S : j * S + S]
    ax = ap[0, i * S : i * S + S]
    ay = ap[1, i * S : i * S + S]
    az = ap[2, i * S : i * S + S]
    mm = ba[i * S : i * S + S]
    for s in range(S):
        x = ax[s]
        y = ay[s]
        z = az[s]
        m = mm[s]
        for t in range(S):
            dx = x - bx[t]
            dy = y - by[t]
            dz = z - bz[t]
            d = dx * dx + dy * dy + dz * dz
            if d < m:
                m = d
        mm[s] = m
    return _max16(mm)


@nb.njit(inline="always", **_JIT)
def _descend(anode, p, bnode, LB) -> int:
    """The leaf (heap index) of B reached from the root by always taking the child whose
    box centre is nearer to the centre of A's node p: doubled centres in the boxes'
    dtype (the seed only sets a first bound, so its rounding does not matter), the
    choice as an index increment, not a branch."""
    cx = anode[0, p] + anode[3, p]
    cy = anode[1, p] + anode[4, p]
    cz = anode[2, p] + anode[5, p]
    q = 1
    while q < LB:
        l = 2 * q
        r = l + 1
        lx = (bnode[0, l] + bnode[3, l]) - cx
        ly = (bnode[1, l] + bnode[4, l]) - cy
        lz = (bnode[2, l] + bnode[5, l]) - cz
        rx = (bnode[0, r] + bnode[3, r]) - cx
        ry = (bnode[1, r] + bnode[4, r]) - cy
        rz = (bnode[2, r] + bnode[5, r]) - cz
        q = l + ((rx * rx + ry * ry + rz * rz) < (lx * lx + ly * ly + lz * lz))
    return q


@nb.njit(inline="always", **_JIT)
def _any_closer(ap, i, ba, bnode, k) -> bool:
    """Whether some point of A's leaf i is nearer to B's node box k than its current
    minimum (``ba``): the per-point lower bound, computed in the points' dtype with the
    same operation order as a distance (see the module docstring)."""
    xlo = bnode[0, k]
    ylo = bnode[1, k]
    zlo = bnode[2, k]
    xhi = bnode[3, k]
    yhi = bnode[4, k]
    zhi = bnode[5, k]
    ax = ap[0, i * S : i * S + S]
    ay = ap[1, i * S : i * S + S]
    az = ap[2, i * S : i * S + S]
    mm = ba[i * S : i * S + S]
    z0 = xlo - xlo
    c = np.int32(0)
    for s in range(S):
        x = ax[s]
        y = ay[s]
        z = az[s]
        tx = max(max(xlo - x, x - xhi), z0)
        ty = max(max(ylo - y, y - yhi), z0)
        tz = max(max(zlo - z, z - zhi), z0)
        c |= np.int32((tx * tx + ty * ty + tz * tz) < mm[s])
    return c != 0


def _make_direction(bounded: bool):
    """The direction kernel, with (``bounded``) or without the early stop: a
    compile-time switch, so the matrix kernel carries no per-leaf test."""

    @nb.njit(inline="always", **_JIT)
    def _direction(ap, anode, asrt, bp, bnode, LB, ba, gap, cand, base, limit, rest, other) -> tuple:
        """``ba[k] = min_b |a_k - b|^2`` for every slot k of A (steps 1-4 of the module
        docstring); ``gap (LB,)``, ``cand (>= ceil(LB / 64),)`` int64 scratch.

        The real points' minima are summed (float64) leaf by leaf, in slot order; bounded,
        after each leaf i, if ``base + sum / P > limit`` the direction stops (the rest of ``ba`` is then
        undefined). The sum only grows and rounding is monotone, so a stopped pair's CD
        (``base`` plus the full mean, the same expression) is ``> limit`` too. It also
        stops if ``(base + (sum + rest[i + 1]) / P + other) * KEEP_K > limit``, where
        ``rest (LA + 1,)`` float64 holds lower bounds of the exact sums of the minima of
        leaves ``i..LA-1`` (0 at ``LA``) and ``other`` one of the other direction's
        exact mean (0 when it is done): the computed minima are within 3.1e-7 relative of
        the exact ones and the float64 sums within ``P 2^-53``, so the pair's computed CD
        is ``>= (1 - 3.2e-7)`` times that expression ``> limit`` (``KEEP_K = 1 - 1e-6``).
        Zeros make the test no stronger than the first. Returns
        ``(distances computed, sum, stopped)``."""
        LA = asrt.shape[0] - 1
        P = asrt[LA]
        total = 0.0
        bxlo = bnode[0, LB : 2 * LB]
        bylo = bnode[1, LB : 2 * LB]
        bzlo = bnode[2, LB : 2 * LB]
        bxhi = bnode[3, LB : 2 * LB]
        byhi = bnode[4, LB : 2 * LB]
        bzhi = bnode[5, LB : 2 * LB]
        evals = 0
        NW = (LB + 63) // 64  # candidate bitmask words
        WL = min(LB, 64)  # leaves per word
        for i in range(LA):
            axlo = anode[0, LA + i]
            aylo = anode[1, LA + i]
            azlo = anode[2, LA + i]
            axhi = anode[3, LA + i]
            ayhi = anode[4, LA + i]
            azhi = anode[5, LA + i]
            z0 = axlo - axlo
            j0 = _descend(anode, LA + i, bnode, LB) - LB  # 1. seed
            for t in range(S):
                ba[i * S + t] = math.inf
            bound = _rows(ap, bp, i, j0, ba)
            evals += S * S
            for w in range(NW):  # 2. box gaps to every leaf of B, bitmask of those below bound (vectorised)
                gw = gap[w * WL : w * WL + WL]
                xlo = bxlo[w * WL : w * WL + WL]
                ylo = bylo[w * WL : w * WL + WL]
                zlo = bzlo[w * WL : w * WL + WL]
                xhi = bxhi[w * WL : w * WL + WL]
                yhi = byhi[w * WL : w * WL + WL]
                zhi = bzhi[w * WL : w * WL + WL]
                bits = np.int64(0)
                for t in range(WL):
                    tx = max(max(xlo[t] - axhi, axlo - xhi[t]), z0)
                    ty = max(max(ylo[t] - ayhi, aylo - yhi[t]), z0)
                    tz = max(max(zlo[t] - azhi, azlo - zhi[t]), z0)
                    g = tx * tx + ty * ty + tz * tz
                    gw[t] = g
                    bits |= np.int64(g < bound) << t
                cand[w] = bits
            cand[j0 // WL] &= ~(np.int64(1) << (j0 % WL))
            w0 = j0 // WL
            for ww in range(NW):  # 3. candidates: the seed's word first, lowest leaf first
                w = w0 ^ ww
                bits = cand[w]
                while bits != 0:
                    j = w * WL + _ctz(bits)
                    bits &= bits - 1
                    if gap[j] >= bound or not _any_closer(ap, i, ba, bnode, LB + j):  # 4.
                        continue
                    bound = _rows(ap, bp, i, j, ba)
                    evals += S * S
            if bounded:
                for t in range(asrt[i + 1] - asrt[i]):  # the real points of the leaf, not its padding
                    total += np.float64(ba[i * S + t])
                if base + total / P > limit or (base + (total + rest[i + 1]) / P + other) * KEEP_K > limit:
                    return evals, total, True
        if not bounded:  # the same sum, in the same order
            for i in range(LA):
                for t in range(asrt[i + 1] - asrt[i]):
                    total += np.float64(ba[i * S + t])
        return evals, total, False

    return _direction


_direction = _make_direction(False)
_direction_bounded = _make_direction(True)


NO_LIMIT = np.finfo(np.float64).max  # a finite "no limit": the kernels compare with it
KEEP_K = 1.0 - 1e-6  # margin of every test that uses a lower bound (see _make_direction)


def _make_pair(direction):
    @nb.njit(inline="always", **_JIT)
    def _pair(ap, anode, asrt, bp, bnode, bsrt, ba, bb, gap, cand, limit, ra, rb) -> tuple:
        """``(CD, distances computed, stopped)``: ``stopped`` (CD undefined) as soon as the
        CD is known to exceed ``limit`` (bounded kernel only; see :func:`_make_direction`).
        A flag, not an infinite CD: the kernels' fast-math flags let LLVM assume that no
        float operation meets an infinity. ``ra (LA + 1,)``, ``rb (LB + 1,)``: the lower
        bounds of the remaining sums of each direction (see :func:`_make_direction`;
        zeros: none)."""
        evals, ta, stop = direction(ap, anode, asrt, bp, bnode, bsrt.shape[0] - 1, ba, gap, cand, 0.0, limit, ra,
                                    rb[0] / bsrt[bsrt.shape[0] - 1])
        if stop:
            return 0.0, evals, True
        mean_a = ta / asrt[asrt.shape[0] - 1]
        e, tb, stop = direction(bp, bnode, bsrt, ap, anode, asrt.shape[0] - 1, bb, gap, cand, mean_a, limit, rb, 0.0)
        return mean_a + tb / bsrt[bsrt.shape[0] - 1], evals + e, stop

    return _pair


_pair = _make_pair(_direction)
_pair_bounded = _make_pair(_direction_bounded)


@nb.njit(**_JIT)
def pair_chamfer(ap, anode, asrt, bp, bnode, bsrt, ba, bb, gap, cand, limit=NO_LIMIT) -> tuple:
    """CD of one pair: both directions (see the module docstring).

    ``ap (3, LA S)``, ``anode (6, 2 LA)`` in the points' dtype, ``asrt (LA + 1,)`` (and
    B's); scratch ``ba (LA S,)``, ``bb (LB S,)`` in the points' dtype, ``gap
    (max(LA, LB),)`` in the points' dtype, ``cand`` int64 of the same length. On return
    ``ba`` / ``bb`` hold every slot's squared nearest-neighbour distance. Returns
    ``(CD, distances computed)``; with ``limit``, ``(inf, ...)`` once the CD is known to
    be above it (``ba`` / ``bb`` then incomplete).
    """
    _wide_vectors()
    ra = np.zeros(asrt.shape[0])
    rb = np.zeros(bsrt.shape[0])
    if limit == NO_LIMIT:
        cd, evals, stop = _pair(ap, anode, asrt, bp, bnode, bsrt, ba, bb, gap, cand, limit, ra, rb)
    else:
        cd, evals, stop = _pair_bounded(ap, anode, asrt, bp, bnode, bsrt, ba, bb, gap, cand, limit, ra, rb)
    return (math.inf if stop else cd), evals


@nb.njit(**_JIT)
def chamfer_pairs(apts, anode, asrt, bpts, bnode, bsrt, ii, jj, out) -> int:
    """``out[k] = CD(A[ii[k]], B[jj[k]])`` for a list of pairs; returns the distances
    computed. ``apts (N, 3, L S)``, ``anode (N, 6, 2L)``; B likewise, same dtype."""
    _wide_vectors()
    LA = asrt.shape[0] - 1
    LB = bsrt.shape[0] - 1
    ba = np.empty(LA * S, apts.dtype)
    bb = np.empty(LB * S, bpts.dtype)
    gap = np.empty(max(LA, LB), apts.dtype)
    cand = np.empty(max(LA, LB), np.int64)
    ra = np.zeros(LA + 1)
    rb = np.zeros(LB + 1)
    evals = 0
    for k in range(ii.shape[0]):
        i = ii[k]
        j = jj[k]
        cd, e, _ = _pair(apts[i], anode[i], asrt, bpts[j], bnode[j], bsrt, ba, bb, gap, cand, NO_LIMIT, ra, rb)
        out[k] = cd
        evals += e
    return evals


@nb.njit(**_JIT)
def coarse_chamfer(anode, bnode, level, out) -> None:
    """``out[a, b]``: the (squared, both ways, summed) Chamfer distance between the box
    centres of the ``level`` nodes ``[level, 2 level)`` of A's and of B's trees: a cheap
    proxy that orders the candidates of :func:`nearest_bounded` when no bound is used (not a bound)."""
    _wide_vectors()
    m = level
    ca = np.empty((anode.shape[0], 3, m))
    cb = np.empty((bnode.shape[0], 3, m))
    for a in range(anode.shape[0]):
        for c in range(3):
            for t in range(m):
                ca[a, c, t] = 0.5 * (np.float64(anode[a, c, m + t]) + np.float64(anode[a, 3 + c, m + t]))
    for b in range(bnode.shape[0]):
        for c in range(3):
            for t in range(m):
                cb[b, c, t] = 0.5 * (np.float64(bnode[b, c, m + t]) + np.float64(bnode[b, 3 + c, m + t]))
    rmin = np.empty(m)
    cmin = np.empty(m)
    for a in range(anode.shape[0]):
        for b in range(bnode.shape[0]):
            for t in range(m):
                cmin[t] = 1e300  # finite: see _pair on infinities under fast math
            for s in range(m):
                x = ca[a, 0, s]
                y = ca[a, 1, s]
                z = ca[a, 2, s]
                r = 1e300
                for t in range(m):
                    dx = x - cb[b, 0, t]
                    dy = y - cb[b, 1, t]
                    dz = z - cb[b, 2, t]
                    d = dx * dx + dy * dy + dz * dz
                    r = min(r, d)
                    cmin[t] = min(cmin[t], d)
                rmin[s] = r
            out[a, b] = rmin.sum() / m + cmin.sum() / m


# --------------------------------------------------------------------------- #
# grid lower bound of the Chamfer distance (see spodify.metrics.chamfer.CloudGrid)
# --------------------------------------------------------------------------- #
GRID = 16  # default cells per axis of the bound's grid (a power of two)
_FAR = 1e300  # the open side of a border cell: finite (fast math assumes no infinities)


@nb.njit(inline="always", **_JIT)
def _cell_of(x, G) -> int:
    """Cell (0..G-1) along one axis of a coordinate: ``[-0.5 + i / G, -0.5 + (i + 1) / G)``
    for interior cells, the border cells extended to the open half-lines. The cell edges
    are exact in float64 (G a power of two) and the membership is checked by exact
    comparisons, so the point lies in its cell's (extended) box whatever the rounding of
    the first guess."""
    v = np.float64(x)
    f = min(max((v + 0.5) * G, -1.0), np.float64(G))
    i = min(max(int(math.floor(f)), 0), G - 1)
    while i > 0 and v < -0.5 + i / G:
        i -= 1
    while i < G - 1 and v >= -0.5 + (i + 1) / G:
        i += 1
    return i


@nb.njit(inline="always", **_JIT)
def _edge_lo(i, G) -> float:
    return -_FAR if i == 0 else -0.5 + i / G


@nb.njit(inline="always", **_JIT)
def _edge_hi(i, G) -> float:
    return _FAR if i == G - 1 else -0.5 + (i + 1) / G


@nb.njit(inline="always", **_JIT)
def _box_gap(node, q, xlo, ylo, zlo, xhi, yhi, zhi) -> float:
    """Squared gap (float64) between node box q and the box ``[xlo, xhi] x ...``; every
    computed point gap of a point in the node box is ``>=`` it (monotone rounding)."""
    tx = max(max(xlo - np.float64(node[3, q]), np.float64(node[0, q]) - xhi), 0.0)
    ty = max(max(ylo - np.float64(node[4, q]), np.float64(node[1, q]) - yhi), 0.0)
    tz = max(max(zlo - np.float64(node[5, q]), np.float64(node[2, q]) - zhi), 0.0)
    return tx * tx + ty * ty + tz * tz


@nb.njit(**_JIT)
def grid_sketch(pts, nodes, starts, G, cells, counts, ncell, ell, pcell) -> None:
    """The bound's data of clouds ``pts (N, 3, L S)``, ``nodes (N, 6, 2L)`` (an index):

    * ``cells (N, C)`` int32 (``C >= min(P, G^3)``): the occupied cells of each cloud
      (cell id ``(i G + j) G + k``), ascending, ``ncell (N,)`` int64 of them;
    * ``counts (N, C)`` float64: the cloud's points in each of those cells;
    * ``ell (N, G^3)`` float32: a lower bound of ``min_{x in box(c), b in cloud} |x - b|^2``
      for every cell c (border boxes extended outwards; 0 for an occupied cell);
    * ``pcell (N, L S)`` int32: the cell of every slot's point.

    ``ell`` is found by a nearest-neighbour search from the cell box down the cloud's
    tree (node boxes prune; leaves' real points, not padding, are measured), in float64;
    the minimum ``m`` is stored as ``float32(m (1 - 2^-20))``, below the exact value (m's
    relative error is a few ``2^-53``, the cast's at most ``2^-24``)."""
    N = pts.shape[0]
    L = starts.shape[0] - 1
    G3 = G * G * G
    occ = np.zeros(G3, np.int64)
    stack = np.empty(128, np.int64)
    for n in range(N):
        p = pts[n]
        node = nodes[n]
        occ[:] = 0
        for leaf in range(L):
            for t in range(starts[leaf + 1] - starts[leaf]):
                k = leaf * S + t
                cc = (_cell_of(p[0, k], G) * G + _cell_of(p[1, k], G)) * G + _cell_of(p[2, k], G)
                occ[cc] += 1
                pcell[n, k] = cc
            for t in range(starts[leaf + 1] - starts[leaf], S):  # padding: the leaf's first point
                pcell[n, leaf * S + t] = pcell[n, leaf * S]
        m = 0
        for c in range(G3):
            if occ[c] > 0:
                cells[n, m] = c
                counts[n, m] = occ[c]
                m += 1
                ell[n, c] = 0.0
                continue
            ci = c // (G * G)
            cj = (c // G) % G
            ck = c % G
            xlo, xhi = _edge_lo(ci, G), _edge_hi(ci, G)
            ylo, yhi = _edge_lo(cj, G), _edge_hi(cj, G)
            zlo, zhi = _edge_lo(ck, G), _edge_hi(ck, G)
            best = _FAR
            stack[0] = 1
            sp = 1
            while sp > 0:
                sp -= 1
                q = stack[sp]
                if _box_gap(node, q, xlo, ylo, zlo, xhi, yhi, zhi) >= best:
                    continue
                if q >= L:  # a leaf: its real points
                    leaf = q - L
                    for t in range(starts[leaf + 1] - starts[leaf]):
                        k = leaf * S + t
                        x = np.float64(p[0, k])
                        y = np.float64(p[1, k])
                        z = np.float64(p[2, k])
                        tx = max(max(xlo - x, x - xhi), 0.0)
                        ty = max(max(ylo - y, y - yhi), 0.0)
                        tz = max(max(zlo - z, z - zhi), 0.0)
                        best = min(best, tx * tx + ty * ty + tz * tz)
                else:  # the nearer child on top of the stack
                    gl = _box_gap(node, 2 * q, xlo, ylo, zlo, xhi, yhi, zhi)
                    gr = _box_gap(node, 2 * q + 1, xlo, ylo, zlo, xhi, yhi, zhi)
                    near, far = (2 * q, 2 * q + 1) if gl <= gr else (2 * q + 1, 2 * q)
                    stack[sp] = far
                    stack[sp + 1] = near
                    sp += 2
            ell[n, c] = np.float32(min(best * (1.0 - 2.0**-20), 3e38))
        ncell[n] = m


@nb.njit(**_JIT)
def grid_bounds(acells, acounts, ancell, aell, ap, bcells, bcounts, bncell, bell, bp, rows, out) -> None:
    """``out[k, j] = sum_c counts_A(c) ell_B(c) / P_A + sum_c counts_B(c) ell_A(c) / P_B``
    for ``a = rows[k]`` and every cloud j of B (arrays of :func:`grid_sketch`; ``ap``,
    ``bp``: points per cloud): a lower bound of CD(A[a], B[j]), in float64. Loop order
    keeps one cloud of B in cache for all rows."""
    for j in range(bell.shape[0]):
        for k in range(rows.shape[0]):
            a = rows[k]
            s = 0.0
            for t in range(ancell[a]):
                s += acounts[a, t] * np.float64(bell[j, acells[a, t]])
            r = 0.0
            for t in range(bncell[j]):
                r += bcounts[j, t] * np.float64(aell[a, bcells[j, t]])
            out[k, j] = s / ap + r / bp


@nb.njit(**_JIT)
def _rest(pcell, ell, srt, out) -> None:
    """``out[i]``: the sum over the real points of leaves ``i..L-1`` of ``ell`` at their
    cells (float64; ``out[L] = 0``): lower bounds of the remaining sums of one direction."""
    L = srt.shape[0] - 1
    acc = 0.0
    out[L] = 0.0
    for i in range(L - 1, -1, -1):
        for t in range(srt[i + 1] - srt[i]):
            acc += np.float64(ell[pcell[i * S + t]])
        out[i] = acc


@nb.njit(**_JIT)
def nearest_bounded(apts, anode, asrt, bpts, bnode, bsrt, rows, order, bound, skip, keep, out_d, out_i, stats,
                    refine, apcell, aell, bpcell, bell) -> int:
    """The nearest cloud of B for each row of A, with a lower bound: for ``a = rows[k]`` the candidates of B
    are tried in ``order[k]`` (ascending ``bound[k]``), ``skip[k]`` (an index of B, or
    -1) is left out, and the search stops at the first candidate with
    ``bound[k, b] * keep > best`` (``keep = 1 - 1e-6``; see
    :func:`spodify.metrics.chamfer.nearest_chamfer` for why nothing after it can be the
    nearest or tie it). Ties go to the lowest index of B. No candidate: ``(NO_LIMIT, -1)``.
    ``stats[k] = (pairs computed, pairs pruned, distances computed)``. With ``refine``
    each computed pair also stops as soon as its partial sums plus the grid bound of the
    points still to do exceed the best (see :func:`_make_direction`): ``apcell``, ``aell``
    / ``bpcell``, ``bell`` are :func:`grid_sketch`'s ``pcell`` and ``ell`` of A and B. With ``bound``
    all 0 and ``order`` by :func:`coarse_chamfer` this is the search without the bound
    (every candidate computed, stopping early above the best). Returns the distances
    computed."""
    _wide_vectors()
    LA = asrt.shape[0] - 1
    LB = bsrt.shape[0] - 1
    ba = np.empty(LA * S, apts.dtype)
    bb = np.empty(LB * S, bpts.dtype)
    gap = np.empty(max(LA, LB), apts.dtype)
    cand = np.empty(max(LA, LB), np.int64)
    ra = np.zeros(LA + 1)
    rb = np.zeros(LB + 1)
    evals = 0
    M = order.shape[1]
    for k in range(rows.shape[0]):
        a = rows[k]
        best = NO_LIMIT
        bi = -1
        done = 0
        seen = 0
        e0 = evals
        for q in range(M):
            b = order[k, q]
            if b == skip[k]:
                continue
            if bound[k, b] * keep > best:
                break
            seen += 1
            if refine and best != NO_LIMIT:
                _rest(apcell[a], bell[b], asrt, ra)
                _rest(bpcell[b], aell[a], bsrt, rb)
            cd, e, stop = _pair_bounded(apts[a], anode[a], asrt, bpts[b], bnode[b], bsrt, ba, bb, gap, cand, best, ra, rb)
            evals += e
            done += 1
            if not stop and (cd < best or (cd == best and b < bi)):
                best = cd
                bi = b
        out_d[k] = best
        out_i[k] = bi
        stats[k, 0] = done
        stats[k, 1] = M - (1 if 0 <= skip[k] < M else 0) - seen
        stats[k, 2] = evals - e0
    return evals
