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

1. the squared box gap from leaf i to every leaf box of B (one vectorised loop);
2. seed: the leaf of B reached by descending B's tree towards the nearer box centre
   gives every point a first minimum and ``bound`` a finite value;
3. candidates: the leaves of B whose gap is below ``bound`` (a branch-free compaction);
4. for each candidate still below the (shrinking) ``bound``: the gap from each of the
   16 points to the leaf's box is compared with that point's own minimum, and only if
   some point could improve is the 16 x 16 block of distances computed.

Exactness: a skipped leaf's box is at least ``g`` (leaf gap, or a point's own gap) from
the points it was skipped for, and ``g`` is not below their minima. Gaps are computed in
the points' dtype with the same operations in the same order as a distance
(``(t_x^2 + t_y^2) + t_z^2`` with ``t_c = max(lo_c - a_c, a_c - hi_c, 0)``); for a point b
in the box ``|a_c - b_c| >= t_c`` exactly, and IEEE rounding is monotone, so every
*computed* distance to the box is ``>=`` the computed gap: no skipped candidate could
have lowered a computed minimum, and the minima equal brute force in the same
arithmetic bit for bit (tests/test_chamfer_engine.py checks it). The block loop (16 x
16 distances, no branch, no store in the inner loop, leaf views so that indices need no
wraparound checks) is the form LLVM vectorises; a store or a branch per point in it made
it several times slower, as did 8-point blocks (their fully unrolled loops stay scalar).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# nnan/ninf/nsz let LLVM vectorise the min reductions (inputs are checked finite);
# no reassociation, so sums are summed in order.
_JIT = dict(nogil=True, cache=True, error_model="numpy", fastmath={"nnan", "ninf", "nsz"})
S = 16  # slots per leaf: a compile-time trip count, so the distance loops are unrolled and vectorised


def leaf_starts(p: int, leaf_size: int) -> np.ndarray:
    """Leaf boundaries ``(L + 1,)`` int64 of a cloud of ``p`` points: balanced splits
    (``n // 2``, ``n - n // 2``) until every leaf holds at most ``leaf_size`` points."""
    if p < 1 or leaf_size < 1:
        raise ValueError(f"need p >= 1 and leaf_size >= 1, got {p}, {leaf_size}")
    segs = [(0, p)]
    while max(e - s for s, e in segs) > leaf_size:
        segs = [part for s, e in segs for part in ((s, s + (e - s) // 2), (s + (e - s) // 2, e))]
    return np.array([s for s, _ in segs] + [p], dtype=np.int64)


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
def _leaf_max(v, leaf) -> float:
    m = v[leaf * S]
    for t in range(1, S):
        m = max(m, v[leaf * S + t])
    return m


@nb.njit(inline="always", **_JIT)
def _rows(ap, bp, i, j, ba) -> int:
    """Lower ``ba`` of the S points of A's leaf i by their distances to the S points of
    B's leaf j. Written so that LLVM vectorises the loop over A's points (8 lanes of
    float32): leaf views (indices from ``range(S)`` need no wraparound checks), no
    branch in the loop, and the inner loop only loads and reduces. Returns S * S."""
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
    return S * S


@nb.njit(inline="always", **_JIT)
def _slot_mean(v, starts) -> float:
    """Mean over the real points (not the padding slots), summed in float64."""
    total = 0.0
    for leaf in range(starts.shape[0] - 1):
        for t in range(starts[leaf + 1] - starts[leaf]):
            total += np.float64(v[leaf * S + t])
    return total / starts[starts.shape[0] - 1]


@nb.njit(inline="always", **_JIT)
def _cdist2(anode, p, bnode, q) -> float:
    """Squared distance (float64) between the centres of A's node p and B's node q, x4."""
    d = 0.0
    for c in range(3):
        t = (np.float64(anode[c, p]) + np.float64(anode[3 + c, p])) - (np.float64(bnode[c, q]) + np.float64(bnode[3 + c, q]))
        d += t * t
    return d


@nb.njit(inline="always", **_JIT)
def _descend(anode, p, bnode, LB) -> int:
    """The leaf of B reached from the root by always taking the child whose box centre
    is nearer to the centre of A's node p."""
    q = 1
    while q < LB:
        if _cdist2(anode, p, bnode, 2 * q) <= _cdist2(anode, p, bnode, 2 * q + 1):
            q = 2 * q
        else:
            q = 2 * q + 1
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
    c = 0
    for s in range(S):
        x = ax[s]
        y = ay[s]
        z = az[s]
        tx = max(max(xlo - x, x - xhi), z0)
        ty = max(max(ylo - y, y - yhi), z0)
        tz = max(max(zlo - z, z - zhi), z0)
        c += (tx * tx + ty * ty + tz * tz) < mm[s]
    return c > 0


@nb.njit(inline="always", **_JIT)
def _direction(ap, anode, LA, bp, bnode, LB, ba, gap, cand) -> int:
    """``ba[k] = min_b |a_k - b|^2`` for every slot k of A (steps 1-4 of the module
    docstring); ``gap (LB,)``, ``cand (LB,)`` scratch. Returns the distances computed."""
    bxlo = bnode[0, LB : 2 * LB]
    bylo = bnode[1, LB : 2 * LB]
    bzlo = bnode[2, LB : 2 * LB]
    bxhi = bnode[3, LB : 2 * LB]
    byhi = bnode[4, LB : 2 * LB]
    bzhi = bnode[5, LB : 2 * LB]
    evals = 0
    for i in range(LA):
        axlo = anode[0, LA + i]
        aylo = anode[1, LA + i]
        azlo = anode[2, LA + i]
        axhi = anode[3, LA + i]
        ayhi = anode[4, LA + i]
        azhi = anode[5, LA + i]
        z0 = axlo - axlo
        for j in range(LB):  # 1. box gaps to every leaf of B (vectorised)
            tx = max(max(bxlo[j] - axhi, axlo - bxhi[j]), z0)
            ty = max(max(bylo[j] - ayhi, aylo - byhi[j]), z0)
            tz = max(max(bzlo[j] - azhi, azlo - bzhi[j]), z0)
            gap[j] = tx * tx + ty * ty + tz * tz
        j0 = _descend(anode, LA + i, bnode, LB) - LB  # 2. seed
        for t in range(S):
            ba[i * S + t] = math.inf
        evals += _rows(ap, bp, i, j0, ba)
        bound = _leaf_max(ba, i)
        gap[j0] = math.inf
        n = 0
        for j in range(LB):  # 3. candidates, branch-free
            cand[n] = j
            n += gap[j] < bound
        for k in range(n):  # 4. leaf gap, then per-point gaps, then the 16 x 16 block
            j = cand[k]
            if gap[j] >= bound or not _any_closer(ap, i, ba, bnode, LB + j):
                continue
            evals += _rows(ap, bp, i, j, ba)
            bound = _leaf_max(ba, i)
    return evals


@nb.njit(**_JIT)
def pair_chamfer(ap, anode, asrt, bp, bnode, bsrt, ba, bb, gap, cand) -> tuple:
    """CD of one pair: both directions (see the module docstring).

    ``ap (3, LA S)``, ``anode (6, 2 LA)`` in the points' dtype, ``asrt (LA + 1,)`` (and
    B's); scratch ``ba (LA S,)``, ``bb (LB S,)`` in the points' dtype, ``gap
    (max(LA, LB),)`` in the points' dtype, ``cand`` int64 of the same length. On return
    ``ba`` / ``bb`` hold every slot's squared nearest-neighbour distance. Returns
    ``(CD, distances computed)``.
    """
    LA = asrt.shape[0] - 1
    LB = bsrt.shape[0] - 1
    evals = _direction(ap, anode, LA, bp, bnode, LB, ba, gap, cand)
    evals += _direction(bp, bnode, LB, ap, anode, LA, bb, gap, cand)
    return _slot_mean(ba, asrt) + _slot_mean(bb, bsrt), evals


@nb.njit(**_JIT)
def chamfer_pairs(apts, anode, asrt, bpts, bnode, bsrt, ii, jj, out) -> int:
    """``out[k] = CD(A[ii[k]], B[jj[k]])`` for a list of pairs; returns the distances
    computed. ``apts (N, 3, L S)``, ``anode (N, 6, 2L)``; B likewise, same dtype."""
    LA = asrt.shape[0] - 1
    LB = bsrt.shape[0] - 1
    ba = np.empty(LA * S, apts.dtype)
    bb = np.empty(LB * S, bpts.dtype)
    gap = np.empty(max(LA, LB), apts.dtype)
    cand = np.empty(max(LA, LB), np.int64)
    evals = 0
    for k in range(ii.shape[0]):
        i = ii[k]
        j = jj[k]
        cd, e = pair_chamfer(apts[i], anode[i], asrt, bpts[j], bnode[j], bsrt, ba, bb, gap, cand)
        out[k] = cd
        evals += e
    return evals
