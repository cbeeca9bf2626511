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
    out = grid
    for axis in range(3):
        out = lowpass_axis(out, w, axis, mode)
    return out.astype(grid.dtype, copy=False)


def idwt_lowpass(coeffs: np.ndarray, resolution: int, wavelet: str = "coif1", mode: str = "symmetric") -> np.ndarray:
    """Inverse one-level 3D DWT from the low-pass block alone (details zero) → (R, R, R)."""
    out = pywt.idwtn({"aaa": np.asarray(coeffs)}, wavelet, mode=mode)
    return out[:resolution, :resolution, :resolution]


def idwt_lowpass_torch(coeffs, resolution: int, wavelet: str = "coif1", mode: str = "symmetric"):
    """Batched inverse of `dwt_lowpass` in torch (CPU or GPU): (B, c, c, c) → (B, R, R, R).

    Separable: along each axis an upsampling convolution with the reconstruction
    low-pass filter (conv_transpose1d, stride 2), keeping the L − 2 … central samples
    exactly as PyWavelets' idwt does. Matches `idwt_lowpass` to float rounding.
    """
    import torch
    import torch.nn.functional as F

    if mode in ("periodic", "periodization"):
        raise ValueError("the torch inverse supports the non-periodic boundary modes only")
    w = pywt.Wavelet(wavelet)
    filt = torch.as_tensor(w.rec_lo, dtype=coeffs.dtype, device=coeffs.device).view(1, 1, -1)
    start = w.rec_len - 2
    x = coeffs
    for axis in (1, 2, 3):
        x = x.movedim(axis, -1)
        shape = x.shape
        y = F.conv_transpose1d(x.reshape(-1, 1, shape[-1]), filt, stride=2)
        y = y[..., start : start + resolution]
        x = y.reshape(*shape[:-1], y.shape[-1]).movedim(-1, axis)
    return x
