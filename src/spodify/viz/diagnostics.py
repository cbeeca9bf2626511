"""Diagnostics written with every artifact (the paper's truncation figure, Table 2's L2 column).

spectrum.csv              i, σ_i, σ_i², cumulative energy fraction
reconstruction_error.csv  d, relative L2 error of the fit rows (Eckart–Young, exact),
                          max |X − X_d| over up to 64 fit rows, relative L2 error of the
                          projected (held-out) rows (their ‖C‖² from the store: the full rows, or
                          with store_projected=alpha the α records)
spectrum.png              both, plotted against d
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.basis import truncation_errors
from spodify.encoder.store import CoefficientStore
from spodify.io import atomic_path
from spodify.viz.figures import new_figure, save_png


def truncation_grid(rank: int) -> list[int]:
    """d = 1, 2, 4, … plus the paper's 256/512/786/1000 and the full rank, ≤ rank."""
    ds = {1 << k for k in range(0, 20) if (1 << k) <= rank} | {d for d in (256, 512, 786, 1000) if d <= rank} | {rank}
    return sorted(ds)


def linf_errors(alpha: np.ndarray, basis: np.ndarray, read_rows, ds: list[int], block: int = 1 << 16) -> np.ndarray:
    """max |C − α_d V_dᵀ| over the given rows for each d in ds (ascending)."""
    m = basis.shape[0]
    out = np.zeros(len(ds))
    for a in range(0, m, block):
        b = min(m, a + block)
        res = np.asarray(read_rows(a, b), dtype=np.float64)
        prev = 0
        Vb = np.asarray(basis[a:b], dtype=np.float64)
        for j, d in enumerate(ds):
            res -= alpha[:, prev:d] @ Vb[:, prev:d].T
            prev = d
            out[j] = max(out[j], float(np.abs(res).max()))
    return out


def outside_squared_norms(artifact: SpectralArtifact, splits: list[str]) -> np.ndarray:
    """‖C‖² of every row of `splits` (rows outside the basis), in row order: from the store's full rows, or with
    store_projected=alpha (no full row kept) from the α records, where the encoder wrote it from the full row."""
    store = CoefficientStore(artifact.meta["store"], artifact.meta["row_settings"])
    if artifact.meta.get("store_projected") == "alpha":
        return np.array([float(store.alpha_info(k)["sq_norm"]) for s in splits for k in artifact.meta["alpha_keys"][s]])
    return store.matrix([k for s in splits for k in artifact.meta["row_keys"][s]]).squared_norms()


def write_diagnostics(artifact: SpectralArtifact, X, progress: bool = True, linf_rows: int = 64) -> Path:
    """Write spectrum/error CSVs and the plot into the artifact directory; returns the PNG path."""
    root = artifact.root
    sigma = artifact.singular_values
    r = artifact.rank
    fit_norms = X.squared_norms()
    total = float(fit_norms.sum())
    tail = truncation_errors(sigma, total)
    s2 = sigma**2
    with atomic_path(root / "spectrum.csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["i", "sigma", "sigma_sq", "cumulative_energy"])
        for i, (s, c) in enumerate(zip(sigma, np.cumsum(s2) / total), start=1):
            w.writerow([i, f"{s:.10g}", f"{s * s:.10g}", f"{c:.10g}"])

    ds = truncation_grid(r)
    k = min(linf_rows, X.shape[0])
    rows = np.linspace(0, X.shape[0] - 1, k).round().astype(int)
    read = lambda a, b: X.columns(a, b)[rows]  # noqa: E731
    linf = linf_errors(artifact.features[rows], artifact.basis(), read, ds)
    # rows outside the basis (projected, validation, test): ‖C − C V_d V_dᵀ‖² = ‖C‖² − ‖α_d‖² (orthonormal V)
    outside = [s for s in ("projected", "validation", "test") if artifact.num_rows(s)]
    ho = np.concatenate([artifact.rows(s)[0] for s in outside]) if outside else np.zeros((0, r))
    ho_norms = None
    if len(ho):
        ho_norms = outside_squared_norms(artifact, outside)
    with atomic_path(root / "reconstruction_error.csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["d", "rel_l2_fit", "linf_fit", "rel_l2_heldout"])
        for j, d in enumerate(ds):
            l2 = np.sqrt(tail[d] / total)
            l2h = ""
            if ho_norms is not None:
                res = np.clip(ho_norms - (ho[:, :d] ** 2).sum(1), 0, None)
                l2h = f"{np.sqrt(res.sum() / ho_norms.sum()):.6g}"
            w.writerow([d, f"{l2:.6g}", f"{linf[j]:.6g}", l2h])
    return _plot(root, sigma, total, ds, tail, linf)


def _plot(root: Path, sigma, total, ds, tail, linf) -> Path:
    fig = new_figure((10, 3.6))
    axes = fig.subplots(1, 2)
    i = np.arange(1, len(sigma) + 1)
    axes[0].semilogy(i, sigma, lw=1.2)
    axes[0].set_xlabel("index i")
    axes[0].set_ylabel("singular value σ_i")
    ax2 = axes[0].twinx()
    ax2.plot(i, np.cumsum(sigma**2) / total, color="tab:orange", lw=1.0)
    ax2.set_ylabel("cumulative energy", color="tab:orange")
    axes[1].loglog(ds, np.sqrt(np.asarray(tail)[ds] / total) + 1e-12, "o-", label="relative L2 (fit)")
    axes[1].loglog(ds, np.asarray(linf) + 1e-12, "s-", label="L∞ (fit)")
    axes[1].set_xlabel("d")
    axes[1].set_ylabel("coefficient error")
    axes[1].legend()
    fig.tight_layout()
    return save_png(fig, root / "spectrum.png", dpi=110)
