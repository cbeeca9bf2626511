"""Compiled (numba) passes over the R³ field of `encode_mesh`: sign + limiter in one pass, and
the DWT low-pass along one axis. The numpy versions (`limiter.apply_limiter`,
`wavelet.lowpass_axis`) stay the references; these equal them to float32 round-off (tests in
tests/test_wavelet.py and tests/test_limiter.py) and never allocate an R³ temporary.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_JIT = dict(nogil=True, cache=True, fastmath=False, error_model="numpy")

_TANH_CLAMP = 7.90531110763549805  # beyond it the rational tanh below rounds to ±1 in float32


@nb.njit(inline="always", **_JIT)
def tanh32(v):
    """tanh of a float32 as a (13, 6) rational function of v (Eigen's `ptanh_float`): within
    2.7e-7 of tanh (≤ 4.5 ulp, measured over [−3, 3]), branch-free so that loops vectorise."""
    v = min(max(v, np.float32(-_TANH_CLAMP)), np.float32(_TANH_CLAMP))
    v2 = v * v
    p = np.float32(-2.76076847742355e-16)
    p = p * v2 + np.float32(2.00018790482477e-13)
    p = p * v2 + np.float32(-8.60467152213735e-11)
    p = p * v2 + np.float32(5.12229709037114e-08)
    p = p * v2 + np.float32(1.48572235717979e-05)
    p = p * v2 + np.float32(6.37261928875436e-04)
    p = p * v2 + np.float32(4.89352455891786e-03)
    q = np.float32(1.19825839466702e-06)
    q = q * v2 + np.float32(1.18534705686654e-04)
    q = q * v2 + np.float32(2.26843463243900e-03)
    q = q * v2 + np.float32(4.89352518554385e-03)
    r = v * p / q
    return v if abs(v) < np.float32(0.0004) else r


@nb.njit(**_JIT)
def signed_limited(dist, inside, kind, scale, clip, out) -> None:
    """out = g(f), f = −dist where `inside`, else dist (flat float32 arrays; out may be dist
    itself). kind 0: ½ tanh(scale · f) − ½; 1: clip(f, −clip, clip); 2: f (the SDF).
    The sign is arithmetic (dist · (1 − 2 inside)), so each loop vectorises."""
    s = np.float32(scale)
    c = np.float32(clip)
    one = np.float32(1.0)
    two = np.float32(2.0)
    n = dist.shape[0]
    if kind == 2:
        for i in range(n):
            out[i] = dist[i] * (one - two * np.float32(inside[i]))
        return
    # through a small buffer: with out = dist, LLVM does not vectorise the rational tanh (6× slower)
    C = 1 << 14
    buf = np.empty(C, np.float32)
    for a in range(0, n, C):
        b = min(n, a + C)
        _limited_chunk(dist[a:b], inside[a:b], kind, s, c, buf)
        out[a:b] = buf[: b - a]


@nb.njit(**_JIT)
def _limited_chunk(x, inside, kind, s, c, buf) -> None:
    one = np.float32(1.0)
    two = np.float32(2.0)
    half = np.float32(0.5)
    if kind == 0:
        for i in range(x.shape[0]):
            buf[i] = half * tanh32(s * (x[i] * (one - two * np.float32(inside[i])))) - half
    else:
        for i in range(x.shape[0]):
            buf[i] = min(max(x[i] * (one - two * np.float32(inside[i])), -c), c)


@nb.njit(**_JIT)
def any_inside_off_surface(dist, inside) -> bool:
    """Whether some inside cell has a distance > 0 (the SDF has a negative value); stops at the first."""
    for i in range(dist.shape[0]):
        if inside[i] and dist[i] > 0:
            return True
    return False


@nb.njit(**_JIT)
def lowpass_rows(x, h, ext, out) -> None:
    """One axis of the DWT low-pass on x viewed as (A, N, B), the axis the middle one:
    out[a, n, b] = Σ_k h[k] x[a, ext[2n + L − k], b] (ext: the boundary extension of that axis,
    −1 for a zero sample), accumulated in float64, out (A, c, B) in x's dtype."""
    A, _, B = x.shape
    c = out.shape[1]
    L = h.shape[0]
    acc = np.empty(B)
    for a in range(A):
        for n in range(c):
            acc[:] = 0.0
            for k in range(L):
                m = ext[2 * n + L - k]
                if m < 0:
                    continue
                hk = h[k]
                for b in range(B):
                    acc[b] += hk * x[a, m, b]
            for b in range(B):
                out[a, n, b] = acc[b]


@nb.njit(**_JIT)
def lowpass_last(x, h, ext, out) -> None:
    """`lowpass_rows` along the last (contiguous) axis: x (A, N) → out (A, c)."""
    A = x.shape[0]
    c = out.shape[1]
    L = h.shape[0]
    for a in range(A):
        for n in range(c):
            s = 0.0
            for k in range(L):
                m = ext[2 * n + L - k]
                if m >= 0:
                    s += h[k] * x[a, m]
            out[a, n] = s
