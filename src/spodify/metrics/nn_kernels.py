"""Compiled (numba) kernels of the exact nearest-neighbour Chamfer engine; see
:mod:`spodify.metrics.chamfer` (which also bounds the float32 rounding error).

Index of one cloud (built once, reused for every pair it is in): its ``P`` points split
by balanced k-d splits (median along the longest side of each node's bounding box,
counts ``n // 2`` and ``n - n // 2``, so every cloud of ``P`` points has the same leaf
boundaries ``starts``) into ``L = 2**depth`` leaves of at most ``S = 16`` points, stored
as ``pts (3, L S)`` in the input dtype, leaf ``l`` in slots ``[l S, l S + S)`` (a leaf of
fewer points repeats its first point in the spare slots; padding never enters a mean),
and the tight boxes of all nodes, ``node (6, 2L)`` float64 rows ``xlo, ylo, zlo, xhi, yhi,
zhi`` in heap order (root 1, children of ``k`` at ``2k``, ``2k + 1``, leaf ``l`` at ``L + l``).

One pair (A, B), both directions in one traversal, ``ba`` / ``bb`` the current minima of
A's / B's points and ``ua[k]`` / ``ub[k]`` their maxima over node ``k``:

1. Seeds: every leaf of A against the leaf of B reached by descending B's tree towards
   the nearer box centre, and the same for every leaf of B: first finite bounds.
2. Dual-tree traversal from the root pair, nearer child pairs first: a node pair whose
   squared box gap ``g`` satisfies ``g >= ua[p]`` and ``g >= ub[q]`` is dropped; at a leaf
   pair, A's points are compared with all of B's if ``g < ua[p]`` and B's with A's if
   ``g < ub[q]``, and the bounds of both paths to the root are refreshed.

Exactness: every point of a dropped pair is at least ``g`` from every point of the other
node, and ``g`` is not below any current minimum of its node, so no minimum could have
been lowered; ties give the same value. The leaf loop (16 x 16 distances, no branch, no
store in the inner loop, leaf views so that indices need no wraparound checks) is the
form LLVM vectorises; a store or a branch per point in it made it several times slower.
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
    """One cloud ``x (P, 3)`` -> ``pts (3, L S)`` leaf slots, ``node (6, 2L)`` boxes."""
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
    ``node (N, 6, 2L)`` float64."""
    for n in range(X.shape[0]):
        _build_one(X[n], starts, pts[n], node[n])


@nb.njit(inline="always", **_JIT)
def _leaf_max(v, leaf) -> float:
    m = v[leaf * S]
    for t in range(1, S):
        m = max(m, v[leaf * S + t])
    return m


@nb.njit(inline="always", **_JIT)
def _gap2(abox, i, bbox, j) -> float:
    """Squared distance between box i of A and box j of B (0 when they overlap)."""
    g = 0.0
    for c in range(3):
        t = max(bbox[c, j] - abox[3 + c, i], abox[c, i] - bbox[3 + c, j])
        if t > 0.0:
            g += t * t
    return g




@nb.njit(inline="always", **_JIT)
def _raise_bound(u, k, v) -> None:
    """Set node k's bound to v (it only decreases) and refresh its ancestors' maxima."""
    u[k] = v
    while k > 1:
        p = k >> 1
        m = max(u[2 * p], u[2 * p + 1])
        if m == u[p]:
            break
        u[p] = m
        k = p


@nb.njit(inline="always", **_JIT)
def _cdist2(abox, p, bbox, q) -> float:
    d = 0.0
    for c in range(3):
        t = (abox[c, p] + abox[3 + c, p]) - (bbox[c, q] + bbox[3 + c, q])
        d += t * t
    return d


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


@nb.njit(**_JIT)
def pair_chamfer(ap, anode, asrt, bp, bnode, bsrt, ba, bb, ua, ub, stack) -> tuple:
    """CD of one pair (seeds, then the dual-tree traversal; see the module docstring).

    ``ap (3, LA S)``, ``anode (6, 2 LA)``, ``asrt (LA + 1,)`` (and B's); scratch ``ba
    (LA S,)``, ``bb (LB S,)`` in the points' dtype, ``ua (2 LA,)``, ``ub (2 LB,)``,
    ``stack (K, 2)`` int64 with ``K >= 4 (depth_A + depth_B + 1)``. Returns
    ``(CD, distances computed)``.
    """
    LA = asrt.shape[0] - 1
    LB = bsrt.shape[0] - 1
    for k in range(LA * S):
        ba[k] = math.inf
    for k in range(LB * S):
        bb[k] = math.inf
    evals = 0
    for i in range(LA):
        q = _descend(anode, LA + i, bnode, LB)
        evals += _rows(ap, bp, i, q - LB, ba)
    for j in range(LB):
        p = _descend(bnode, LB + j, anode, LA)
        evals += _rows(bp, ap, j, p - LA, bb)
    for i in range(LA):
        ua[LA + i] = _leaf_max(ba, i)
    for k in range(LA - 1, 0, -1):
        ua[k] = max(ua[2 * k], ua[2 * k + 1])
    for j in range(LB):
        ub[LB + j] = _leaf_max(bb, j)
    for k in range(LB - 1, 0, -1):
        ub[k] = max(ub[2 * k], ub[2 * k + 1])
    stack[0, 0] = 1
    stack[0, 1] = 1
    top = 1
    cp = np.empty(4, np.int64)
    cq = np.empty(4, np.int64)
    cd = np.empty(4)
    while top > 0:
        top -= 1
        p = stack[top, 0]
        q = stack[top, 1]
        g = _gap2(anode, p, bnode, q)
        need_a = g < ua[p]
        need_b = g < ub[q]
        if not need_a and not need_b:
            continue
        pl = p >= LA
        ql = q >= LB
        if pl and ql:
            i = p - LA
            j = q - LB
            if need_a:
                evals += _rows(ap, bp, i, j, ba)
                _raise_bound(ua, p, _leaf_max(ba, i))
            if need_b:
                evals += _rows(bp, ap, j, i, bb)
                _raise_bound(ub, q, _leaf_max(bb, j))
            continue
        n = 0
        if not pl and not ql:
            for a in range(2):
                for b in range(2):
                    cp[n] = 2 * p + a
                    cq[n] = 2 * q + b
                    n += 1
        elif not pl:
            for a in range(2):
                cp[n] = 2 * p + a
                cq[n] = q
                n += 1
        else:
            for b in range(2):
                cp[n] = p
                cq[n] = 2 * q + b
                n += 1
        for k in range(n):
            cd[k] = _cdist2(anode, cp[k], bnode, cq[k])
        for k in range(1, n):
            t = k
            while t > 0 and cd[t] > cd[t - 1]:
                cd[t], cd[t - 1] = cd[t - 1], cd[t]
                cp[t], cp[t - 1] = cp[t - 1], cp[t]
                cq[t], cq[t - 1] = cq[t - 1], cq[t]
                t -= 1
        for k in range(n):
            stack[top, 0] = cp[k]
            stack[top, 1] = cq[k]
            top += 1
    return _slot_mean(ba, asrt) + _slot_mean(bb, bsrt), evals


@nb.njit(**_JIT)
def chamfer_pairs(apts, anode, asrt, bpts, bnode, bsrt, ii, jj, out) -> int:
    """``out[k] = CD(A[ii[k]], B[jj[k]])`` for a list of pairs; returns the distances
    computed. ``apts (N, 3, P)``, ``anode (N, 6, 2LA)``; B likewise."""
    LA = asrt.shape[0] - 1
    LB = bsrt.shape[0] - 1
    ba = np.empty(LA * S, apts.dtype)
    bb = np.empty(LB * S, bpts.dtype)
    ua = np.empty(2 * LA)
    ub = np.empty(2 * LB)
    stack = np.empty((4 * (2 + 2 * (LA + LB)), 2), np.int64)
    evals = 0
    for k in range(ii.shape[0]):
        i = ii[k]
        j = jj[k]
        cd, e = pair_chamfer(apts[i], anode[i], asrt, bpts[j], bnode[j], bsrt, ba, bb, ua, ub, stack)
        out[k] = cd
        evals += e
    return evals
