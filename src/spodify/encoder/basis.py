"""Spectral basis: compact SVD of the coefficient matrix (streaming, out of core) and projection.

X (n × m) stacks the flattened low-pass DWT blocks of n shapes as rows. We compute
X = U Σ Vᵀ through the Gram matrix G = X Xᵀ (n × n, float64, accumulated over column
blocks so X never has to sit in memory): G = U Λ Uᵀ, σ = √λ, V = Xᵀ U Σ⁻¹, written
block by block into a memory-mapped float32 array. The spectral features are α = U Σ.

Eckart–Young: ‖X − X_d‖²_F = Σ_{i>d} σ_i², where X_d = α_d V_dᵀ.

The artifact on disk (α, σ, V, ids, meta) is `spodify.encoder.artifact`.
"""

from __future__ import annotations

import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from tqdm.auto import tqdm

# A row source returns the columns [start, stop) of every row as an (n, stop-start) array.
ColumnBlockReader = Callable[[int, int], np.ndarray]


@dataclass
class SpectralBasis:
    """Result of the SVD: α = U Σ (n × r), σ (r,), V (m × r)."""

    features: np.ndarray
    singular_values: np.ndarray
    basis: np.ndarray


def column_blocks(m: int, block: int) -> Iterable[tuple[int, int]]:
    """[start, stop) ranges of width `block` covering 0..m."""
    for start in range(0, m, block):
        yield start, min(m, start + block)


def gram_block(xb: np.ndarray) -> np.ndarray:
    """One column block's share of the Gram matrix: X[:, a:b] X[:, a:b]ᵀ, float64 (n, n)."""
    xb = np.asarray(xb, dtype=np.float64)
    return xb @ xb.T


def factor_gram(gram: np.ndarray, max_rank: int | None = None, rtol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """G = X Xᵀ (n, n) → (σ (r,) descending, U (n, r)) with a deterministic sign per column.

    Singular values below `rtol · σ_max` are dropped (the rank), at most `max_rank` kept;
    the sign makes the largest-magnitude entry of each column of U positive.
    """
    if not np.all(np.isfinite(gram)):
        bad = np.nonzero(~np.isfinite(np.diag(gram)))[0]
        raise ValueError(f"rows {bad[:10].tolist()} of the coefficient matrix are not finite: re-encode those shapes")
    eigvals, eigvecs = np.linalg.eigh(gram)
    order = np.argsort(eigvals)[::-1]
    eigvals, eigvecs = eigvals[order], eigvecs[:, order]
    sigma = np.sqrt(np.clip(eigvals, 0.0, None))
    if sigma[0] <= 0:
        raise ValueError("the coefficient matrix is zero: every shape encoded to the same empty field")
    rank = int(np.sum(sigma > rtol * sigma[0]))
    if max_rank is not None:
        rank = min(rank, int(max_rank))
    sigma, U = sigma[:rank], eigvecs[:, :rank]
    flip = np.sign(U[np.abs(U).argmax(axis=0), np.arange(rank)])
    flip[flip == 0] = 1.0
    return sigma, U * flip


def basis_projector(sigma: np.ndarray, U: np.ndarray) -> np.ndarray:
    """U Σ⁻¹ as float32 (n, r): V = Xᵀ U Σ⁻¹ (V is stored in float32; σ came from float64)."""
    return (U / sigma).astype(np.float32)


def basis_block(xb: np.ndarray, proj: np.ndarray) -> np.ndarray:
    """Rows a:b of V from the column block X[:, a:b] (n, b − a): float32 (b − a, r)."""
    return np.asarray(xb, dtype=np.float32).T @ proj


def _basis_tmp_path(basis_out: str | Path) -> Path:
    """`.basis.npy.<pid>.<random>.tmp` beside `basis_out`: a name of its own per writer,
    so concurrent builders of one artifact never share it."""
    basis_out = Path(basis_out)
    basis_out.parent.mkdir(parents=True, exist_ok=True)
    return basis_out.with_name(f".{basis_out.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def open_basis_memmap(basis_out: str | Path, m: int, rank: int) -> np.memmap:
    """A new float32 (m, r) .npy memory map under a temporary name beside `basis_out`
    (for writers that fill it out of order); `finish_basis` renames it into place. Its
    path is the map's `.filename`."""
    return np.lib.format.open_memmap(_basis_tmp_path(basis_out), mode="w+", dtype=np.float32, shape=(m, rank))


class BasisFileWriter:
    """V (m, r) float32 written to a new .npy file in row order, block after block, with
    plain sequential writes: nothing is mapped, so a basis larger than RAM never counts
    against this process' memory (at m = 130³, r = 512 it is 4.5 GB). `finish()` checks
    every row arrived and renames it into place (`finish_basis`)."""

    def __init__(self, basis_out: str | Path, m: int, rank: int) -> None:
        self.basis_out, self.m, self.rank, self.rows = Path(basis_out), m, rank, 0
        self.filename = _basis_tmp_path(basis_out)
        self._fh = open(self.filename, "wb")
        np.lib.format.write_array_header_1_0(self._fh, {"descr": "<f4", "fortran_order": False, "shape": (m, rank)})

    def write(self, block: np.ndarray) -> None:
        """The next rows of V, (k, r)."""
        block = np.ascontiguousarray(block, dtype="<f4")
        if block.ndim != 2 or block.shape[1] != self.rank:
            raise ValueError(f"a basis block must be (k, {self.rank}), got {block.shape}")
        self._fh.write(block.tobytes())
        self.rows += block.shape[0]

    def abort(self) -> None:
        """Close and delete the temporary file (nothing lands at `basis_out`)."""
        self._fh.close()
        if os.path.exists(self.filename):
            os.unlink(self.filename)

    def finish(self) -> np.ndarray:
        self._fh.close()
        if self.rows != self.m:
            self.abort()
            raise RuntimeError(f"basis incomplete: {self.rows} of {self.m} rows written")
        return finish_basis(self.filename, self.basis_out)


def finish_basis(tmp: str | Path, basis_out: str | Path) -> np.ndarray:
    """Rename the completed temporary basis `tmp` to `basis_out`; returns V as a read-only memory map."""
    os.replace(tmp, basis_out)
    return np.load(basis_out, mmap_mode="r")


def fit_spectral_basis(
    read_columns: ColumnBlockReader | np.ndarray,
    n: int | None = None,
    m: int | None = None,
    max_rank: int | None = None,
    basis_out: str | Path | None = None,
    block_columns: int = 1 << 16,
    rtol: float = 1e-6,
    progress: bool = True,
) -> SpectralBasis:
    """Compact SVD of X (n × m) by the Gram route, streaming over column blocks.

    `read_columns(start, stop)` returns X[:, start:stop] (any float dtype); an array X
    may be passed instead. Singular values below `rtol · σ_max` are dropped (the
    rank), and at most `max_rank` are kept. With `basis_out`, V is written to that
    .npy file in float32 with sequential writes (V need not fit in RAM, and none of it
    stays resident) and returned as a read-only memory map; otherwise in memory. Returns α (n × r, float64), σ (r,), V (m × r, float32).
    The Gram route resolves singular values down to about 1e-8 · σ_max (the square
    root of float64's precision), hence the default `rtol`.
    The block functions (`gram_block`, `factor_gram`, `basis_block`) are the ones the
    Dask backend (`spodify.pipeline.dask_backend.fit_spectral_basis_dask`) runs on its workers.
    """
    if isinstance(read_columns, np.ndarray):
        X = read_columns
        n, m = X.shape
        read_columns = lambda a, b: X[:, a:b]  # noqa: E731
    if n is None or m is None:
        raise ValueError("n and m are required when read_columns is a function")
    if n < 1:
        raise ValueError("cannot fit a spectral basis to zero shapes")

    blocks = list(column_blocks(m, block_columns))
    gram = np.zeros((n, n), dtype=np.float64)
    for a, b in tqdm(blocks, desc="SVD: Gram matrix", disable=not progress, unit="block"):
        gram += gram_block(read_columns(a, b))
    sigma, U = factor_gram(gram, max_rank, rtol)
    rank = sigma.shape[0]

    proj = basis_projector(sigma, U)  # (n, r)
    writer = BasisFileWriter(basis_out, m, rank) if basis_out is not None else None
    V = None if writer else np.empty((m, rank), dtype=np.float32)
    try:
        for a, b in tqdm(blocks, desc="SVD: basis", disable=not progress, unit="block"):
            if writer:
                writer.write(basis_block(read_columns(a, b), proj))
            else:
                V[a:b] = basis_block(read_columns(a, b), proj)
    except BaseException:
        if writer:
            writer.abort()
        raise
    if writer:
        V = writer.finish()
    return SpectralBasis(features=U * sigma, singular_values=sigma, basis=V)


def project(coefficients: np.ndarray, basis: np.ndarray, block_columns: int = 1 << 16) -> np.ndarray:
    """α = C V for coefficient rows C (k × m) and a basis V (m × d); float64 (k × d)."""
    C = np.atleast_2d(coefficients)
    out = np.zeros((C.shape[0], basis.shape[1]), dtype=np.float64)
    for a, b in column_blocks(basis.shape[0], block_columns):
        out += np.asarray(C[:, a:b], dtype=np.float64) @ np.asarray(basis[a:b], dtype=np.float64)
    return out


def reconstruct(features: np.ndarray, basis: np.ndarray, block_rows: int = 1 << 16) -> np.ndarray:
    """C = α V_dᵀ for α (k × d) and V (m × ≥d); float32 (k × m), streamed over blocks of V."""
    alpha = np.atleast_2d(np.asarray(features, dtype=np.float64))
    d = alpha.shape[1]
    m = basis.shape[0]
    out = np.empty((alpha.shape[0], m), dtype=np.float32)
    for a, b in column_blocks(m, block_rows):
        out[:, a:b] = alpha @ np.asarray(basis[a:b, :d], dtype=np.float64).T
    return out


def truncation_errors(singular_values: np.ndarray, total_energy: float | None = None) -> np.ndarray:
    """Eckart–Young tail: e[d] = ‖X − X_d‖²_F = Σ_{i>d} σ_i² for d = 0..r.

    With `total_energy` = ‖X‖²_F the tail also counts energy beyond the kept rank.
    """
    s2 = np.asarray(singular_values, dtype=np.float64) ** 2
    total = s2.sum() if total_energy is None else float(total_energy)
    return np.concatenate([[total], total - np.cumsum(s2)]).clip(min=0.0)
