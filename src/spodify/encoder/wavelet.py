"""One-level 3D discrete wavelet transform, low-pass block only (DESIGN §2).

R³ → c³ with c = ⌊(R + L − 1)/2⌋ for a filter of length L in a non-periodic mode
(coif1: L = 6, 256 → 130, 64 → 34). The inverse takes only the low-pass block, with
every detail block zero, and returns R³.
"""

from __future__ import annotations

import numpy as np
import pywt


def lowpass_shape(resolution: int, wavelet: str = "coif1", mode: str = "symmetric") -> tuple[int, int, int]:
    """Shape of the low-pass block of an R³ grid."""
    c = pywt.dwt_coeff_len(resolution, pywt.Wavelet(wavelet).dec_len, mode)
    return (c, c, c)


# PyWavelets boundary modes that are numpy.pad modes (the extension of x before filtering)
_NUMPY_PAD = {"symmetric": "symmetric", "reflect": "reflect", "zero": "constant", "constant": "edge"}


def lowpass_axis(x: np.ndarray, wavelet: str | pywt.Wavelet, axis: int, mode: str = "symmetric") -> np.ndarray:
    """pywt.dwt(x, wavelet, mode, axis)[0] — the approximation only — in numpy:
    c = ⌊(N + L − 1)/2⌋ outputs a_n = Σ_k h_k x̃[2n + L − k], x̃ the input extended by
    L − 1 samples per side, as L strided multiply-adds (no detail band, no copies per
    output sample). Same dtype as x; other modes go through PyWavelets."""
    w = wavelet if isinstance(wavelet, pywt.Wavelet) else pywt.Wavelet(wavelet)
    if mode not in _NUMPY_PAD:
        return pywt.dwt(x, w, mode=mode, axis=axis)[0]
    h = np.asarray(w.dec_lo, dtype=x.dtype if x.dtype.kind == "f" else np.float64)
    L, N = len(h), x.shape[axis]
    c = pywt.dwt_coeff_len(N, L, mode)
    pad = [(0, 0)] * x.ndim
    pad[axis] = (L - 1, L - 1)
    xe = np.pad(x, pad, mode=_NUMPY_PAD[mode])
    out = None
    for k in range(L):
        sl = [slice(None)] * x.ndim
        sl[axis] = slice(L - k, L - k + 2 * c - 1, 2)
        term = xe[tuple(sl)] * h[k]
        if out is None:
            out = term
        else:
            out += term
    return out


def dwt_lowpass(grid: np.ndarray, wavelet: str = "coif1", mode: str = "symmetric") -> np.ndarray:
    """The 'aaa' block of the one-level 3D DWT of `grid` (R, R, R) → (c, c, c).

    Computed axis by axis keeping only the approximation (`lowpass_axis`), which
    equals pywt.dwtn(grid)['aaa'] to float rounding at a fraction of the cost
    (timings in docs/performance.md).
    """
    grid = np.asarray(grid)
    w = pywt.Wavelet(wavelet)
    if mode in _NUMPY_PAD and grid.ndim == 3 and grid.dtype in (np.float32, np.float64):
        return _dwt_lowpass_compiled(grid, w, mode)
    out = grid
    for axis in range(3):
        out = lowpass_axis(out, w, axis, mode)
    return out.astype(grid.dtype, copy=False)


def _extension(N: int, L: int, mode: str) -> np.ndarray:
    """The sample index of each of the N + 2(L − 1) samples of the extended signal (−1: zero)."""
    idx = np.arange(N, dtype=np.int64)
    if mode == "zero":
        return np.pad(idx, L - 1, mode="constant", constant_values=-1)
    return np.pad(idx, L - 1, mode=_NUMPY_PAD[mode])


def _dwt_lowpass_compiled(grid: np.ndarray, w: pywt.Wavelet, mode: str) -> np.ndarray:
    """`dwt_lowpass` through `field_kernels.lowpass_rows` / `lowpass_last` (the outermost axis
    first, on whole planes; the contiguous one last, on the smallest array): no padded copy,
    float64 accumulation, the result in the grid's dtype."""
    from spodify.encoder import field_kernels as FK

    h = np.asarray(w.dec_lo, dtype=np.float64)
    L = len(h)
    x = np.ascontiguousarray(grid)
    for axis in range(3):
        N = x.shape[axis]
        c = pywt.dwt_coeff_len(N, L, mode)
        ext = _extension(N, L, mode)
        out = np.empty(x.shape[:axis] + (c,) + x.shape[axis + 1 :], dtype=x.dtype)
        if axis < 2:
            A, B = int(np.prod(x.shape[:axis])), int(np.prod(x.shape[axis + 1 :]))
            FK.lowpass_rows(x.reshape(A, N, B), h, ext, out.reshape(A, c, B))
        else:
            FK.lowpass_last(x.reshape(-1, N), h, ext, out.reshape(-1, c))
        x = out
    return x


def idwt_lowpass(coeffs: np.ndarray, resolution: int, wavelet: str = "coif1", mode: str = "symmetric") -> np.ndarray:
    """Inverse one-level 3D DWT from the low-pass block alone (details zero) → (R, R, R)."""
    out = pywt.idwtn({"aaa": np.asarray(coeffs)}, wavelet, mode=mode)
    return out[:resolution, :resolution, :resolution]


def synthesis_matrix(resolution: int, wavelet: str = "coif1", mode: str = "symmetric") -> np.ndarray:
    """The inverse along one axis as an (R, c) matrix: column j is PyWavelets' `idwt` of the
    j-th unit low-pass coefficient with a zero detail band, cut to the first R samples (as
    `idwt_lowpass` cuts). Built by PyWavelets itself, so every boundary mode is exactly
    PyWavelets' (all modes but periodization give the same inverse: `idwt` extends nothing,
    it keeps the central 2c − L + 2 samples of the full convolution; periodization wraps).
    Banded: coif1 has three nonzero taps per row (the even/odd polyphase halves of rec_lo)."""
    w = pywt.Wavelet(wavelet)
    c = pywt.dwt_coeff_len(resolution, w.dec_len, mode)
    return pywt.idwt(np.eye(c), None, w, mode=mode, axis=0)[:resolution]


class LowpassIDWT:
    """Batched inverse one-level 3D DWT from the low-pass block alone (details zero), in torch.

    (B, c, c, c) → (B, R, R, R) on the coefficients' device and dtype; equal to
    `idwt_lowpass` (PyWavelets `idwtn` with zero details) to float rounding, in every
    PyWavelets mode. The zero details are exploited: along each axis the inverse is the
    banded matrix `synthesis_matrix` (R × c), applied as one small dense GEMM per block of
    `block` output samples against the ≈ block/2 + 2 coefficients it reads, written in place
    into the output (no full-size temporaries, no transposes). The contiguous axis goes
    first, on the smallest array, the outermost last.

    `reuse=True` keeps the two intermediate arrays between calls of the same shape: on these
    VMs a fresh 256³ float32 array costs ~45 ms of page faults, more than the arithmetic;
    pass `out=` for the same reason. Measured in docs/performance.md ("Decoding at 256³").
    """

    def __init__(
        self, resolution: int, wavelet: str = "coif1", mode: str = "symmetric", block: int = 16, reuse: bool = False
    ):
        self.resolution = int(resolution)
        M = synthesis_matrix(resolution, wavelet, mode)
        self.c = M.shape[1]
        self._blocks = []
        for s in range(0, self.resolution, block):
            e = min(self.resolution, s + block)
            nz = np.flatnonzero(np.abs(M[s:e]).sum(axis=0))
            j0, j1 = int(nz[0]), int(nz[-1]) + 1  # periodization's wrapped edge blocks span more
            self._blocks.append((s, e, j0, j1, M[s:e, j0:j1]))
        self._mats: dict = {}  # (dtype, device) → torch copies of the blocks
        self.reuse = reuse
        self._work: dict = {}

    def _blocks_for(self, like):
        import torch

        key = (like.dtype, like.device)
        if key not in self._mats:
            to = dict(dtype=like.dtype, device=like.device)
            self._mats[key] = [
                (s, e, j0, j1, torch.as_tensor(Mb, **to), torch.as_tensor(Mb.T.copy(), **to))
                for s, e, j0, j1, Mb in self._blocks
            ]
        return self._mats[key]

    def _buffer(self, name: str, shape: tuple, like):
        import torch

        if not self.reuse:
            return torch.empty(shape, dtype=like.dtype, device=like.device)
        buf = self._work.get(name)
        if buf is None or buf.shape != shape or buf.dtype != like.dtype or buf.device != like.device:
            buf = self._work[name] = torch.empty(shape, dtype=like.dtype, device=like.device)
        return buf

    def __call__(self, coeffs, out=None):
        import torch

        c, R = self.c, self.resolution
        if coeffs.ndim != 4 or tuple(coeffs.shape[1:]) != (c, c, c):
            raise ValueError(f"expected (B, {c}, {c}, {c}) low-pass blocks, got {tuple(coeffs.shape)}")
        B = coeffs.shape[0]
        blocks = self._blocks_for(coeffs)
        x = coeffs.contiguous().view(B * c * c, c)
        t1 = self._buffer("t1", (B * c * c, R), coeffs)  # (B, c, c, R)
        for s, e, j0, j1, _, MbT in blocks:  # last axis: right-multiply
            torch.mm(x[:, j0:j1], MbT, out=t1[:, s:e])
        x = t1.view(B * c, c, R)
        t2 = self._buffer("t2", (B * c, R, R), coeffs)  # (B, c, R, R)
        for s, e, j0, j1, Mb, _ in blocks:  # middle axis
            torch.matmul(Mb, x[:, j0:j1], out=t2[:, s:e])
        x = t2.view(B, c, R * R)
        if out is None:
            out = torch.empty((B, R, R, R), dtype=coeffs.dtype, device=coeffs.device)
        elif tuple(out.shape) != (B, R, R, R) or not out.is_contiguous() or out.dtype != coeffs.dtype:
            raise ValueError(f"out must be a contiguous {(B, R, R, R)} {coeffs.dtype} tensor")
        o = out.view(B, R, R * R)
        for s, e, j0, j1, Mb, _ in blocks:  # outermost axis
            torch.matmul(Mb, x[:, j0:j1], out=o[:, s:e])
        return out


def idwt_lowpass_torch(coeffs, resolution: int, wavelet: str = "coif1", mode: str = "symmetric"):
    """Batched inverse of `dwt_lowpass` in torch (CPU or GPU): (B, c, c, c) → (B, R, R, R).

    `LowpassIDWT` without buffer reuse. Matches `idwt_lowpass` to float rounding.
    """
    return LowpassIDWT(resolution, wavelet, mode)(coeffs)
