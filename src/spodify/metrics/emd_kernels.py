"""Compiled (numba) auction solver for the earth mover's distance between two clouds of
equal size; see :func:`spodify.metrics.chamfer.pairwise_emd` (``method="auction"``).

Problem: ``n`` points ``a_i`` and ``n`` points ``b_j`` with uniform weights; the optimal
transport plan is a permutation ``s`` (Birkhoff), and EMD is
``min_s (1/n) sum_i |a_i - b_s(i)|`` (Euclidean, not squared: PointFlow's
``match_cost / n``).

Auction (Bertsekas; forward, Gauss-Seidel, with epsilon scaling), cost matrix
``C[i, j] = |a_i - b_j|`` stored in float32 (recomputing a row at every bid, sqrt included,
was slower), prices ``p_j`` in float64:

* a free person i finds its best object ``j1 = argmin_j (C[i, j] + p_j)`` with value
  ``w1`` and the second-best value ``w2``, raises ``p_j1`` by ``w2 - w1 + eps`` and takes
  ``j1``, freeing its previous owner;
* when every person holds an object the assignment satisfies eps-complementary
  slackness: ``C[i, s(i)] + p_s(i) <= min_j (C[i, j] + p_j) + eps``; then eps is divided
  by ``scale`` and the assignment (not the prices) is reset, down to ``eps_final``.

Certificate: for any prices, ``D = sum_i min_j (C[i, j] + p_j) - sum_j p_j`` is a lower
bound on the optimal cost (LP duality); eps-CS gives ``cost - D <= n eps``. The kernel
returns the assignment's cost and ``D``, both divided by ``n``, so every value comes
with its own bracket ``EMD in [D/n, cost/n]`` and ``cost/n - EMD <= eps_final``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_JIT = dict(nogil=True, cache=True, error_model="numpy", fastmath={"nnan", "ninf", "nsz"})


@nb.njit(**_JIT)
def _cost(a, b, C) -> float:
    """``C[i, j] = |a_i - b_j|`` (float32); returns max C."""
    n = a.shape[0]
    m = 0.0
    bx = b[:, 0].copy()
    by = b[:, 1].copy()
    bz = b[:, 2].copy()
    for i in range(n):
        x = a[i, 0]
        y = a[i, 1]
        z = a[i, 2]
        row = C[i]
        for j in range(n):
            dx = x - bx[j]
            dy = y - by[j]
            dz = z - bz[j]
            row[j] = np.float32(math.sqrt(dx * dx + dy * dy + dz * dz))
        for j in range(n):
            m = max(m, np.float64(row[j]))
    return m


@nb.njit(**_JIT)
def auction_emd(a, b, eps_final, scale, C, price, owner, held, free) -> tuple:
    """EMD of one pair by the auction (module docstring).

    ``a``, ``b``: ``(n, 3)`` float64; scratch ``C (n, n)`` float32, ``price (n,)``
    float64, ``owner``, ``held``, ``free`` ``(n,)`` int64. Returns ``(cost / n, dual / n,
    bids)``.
    """
    n = a.shape[0]
    cmax = _cost(a, b, C)
    for j in range(n):
        price[j] = 0.0
    eps = max(cmax / 4.0, eps_final)
    bids = 0
    while True:
        for j in range(n):
            owner[j] = -1
        for i in range(n):
            held[i] = -1
            free[i] = n - 1 - i
        nfree = n
        while nfree > 0:
            nfree -= 1
            i = free[nfree]
            row = C[i]
            w1 = math.inf
            for j in range(n):  # best value (a vectorised min reduction)
                w1 = min(w1, np.float64(row[j]) + price[j])
            w2 = math.inf
            ties = 0
            for j in range(n):  # second best: the best above w1, or w1 itself if tied
                w = np.float64(row[j]) + price[j]
                ties += w == w1
                w2 = min(w2, w if w > w1 else math.inf)
            if ties > 1 or n == 1:
                w2 = w1
            j1 = 0
            while np.float64(row[j1]) + price[j1] != w1:  # its first index
                j1 += 1
            price[j1] += (w2 - w1) + eps
            prev = owner[j1]
            owner[j1] = i
            held[i] = j1
            if prev >= 0:
                held[prev] = -1
                free[nfree] = prev
                nfree += 1
            bids += 1
        if eps <= eps_final:
            break
        eps = max(eps / scale, eps_final)
    cost = 0.0
    dual = 0.0
    for i in range(n):
        row = C[i]
        cost += np.float64(row[held[i]])
        w1 = math.inf
        for j in range(n):
            w1 = min(w1, np.float64(row[j]) + price[j])
        dual += w1
    for j in range(n):
        dual -= price[j]
    return cost / n, dual / n, bids


@nb.njit(**_JIT)
def emd_pairs(X, Y, ii, jj, eps_final, scale, out, lower) -> int:
    """``out[k]``, ``lower[k]`` = auction EMD and its dual lower bound of
    ``(X[ii[k]], Y[jj[k]])``; ``X (N, n, 3)``, ``Y (M, n, 3)`` float64. Returns bids."""
    n = X.shape[1]
    C = np.empty((n, n), np.float32)
    price = np.empty(n)
    owner = np.empty(n, np.int64)
    held = np.empty(n, np.int64)
    free = np.empty(n, np.int64)
    bids = 0
    for k in range(ii.shape[0]):
        c, d, nb_ = auction_emd(X[ii[k]], Y[jj[k]], eps_final, scale, C, price, owner, held, free)
        out[k] = c
        lower[k] = d
        bids += nb_
    return bids
