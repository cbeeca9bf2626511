"""Fixtures for tests and benchmarks: synthetic spectral artifacts, and CGAL's real meshes.

`cgal_tarball(cache)` finds or fetches CGAL's data set (Debian's libcgal-demo, with
`apt-get download`, no install). `make_synthetic_artifact` writes a complete artifact directory that
`SpectralArtifact.load` accepts:

- basis="svd": a genuine low-rank coefficient matrix X (n × m) is factorised with
  `fit_spectral_basis`, held-out rows are projected through the basis, exactly as the
  encoder does. Small m only (X is held in memory).
- basis="shapes": n random boxes-and-ellipsoid "tables" on an R³ grid go through the
  real encoder numerics (limiter → one-level DWT low-pass → SVD), so the artifact
  decodes to meshes with `spodify.encoder.decode.decode_features` (coeff_shape follows from R).
- basis="random": α with a decaying spectrum and a random orthonormal V (m × r) without
  any X, for timing at the paper's sizes (m = 130³). For m·r ≤ 2²⁶ V is the Q of a
  random Gaussian matrix; above that the columns have disjoint random supports with
  entries ±1/√(m/r) (exactly orthonormal, dense storage, built in seconds — a QR of a
  2.2M × 512 matrix would take minutes and ~10 GB).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from spodify.encoder.artifact import SpectralArtifact, save_artifact
from spodify.encoder.basis import SpectralBasis, fit_spectral_basis, project
from spodify.encoder.limiter import apply_limiter
from spodify.encoder.wavelet import dwt_lowpass, lowpass_shape


def _orthonormal(m: int, r: int, rng: np.random.Generator, out: np.ndarray) -> None:
    if m * r <= 1 << 26:
        Q, _ = np.linalg.qr(rng.standard_normal((m, r)))
        out[:] = Q.astype(np.float32)
        return
    rows = rng.permutation(m)
    per = m // r
    out[:] = 0.0
    for j in range(r):
        idx = rows[j * per : (j + 1) * per]
        out[idx, j] = (rng.choice([-1.0, 1.0], size=per) / np.sqrt(per)).astype(np.float32)


def _table_sdf(R: int, rng: np.random.Generator) -> np.ndarray:
    """Approximate SDF (negative inside) of a random table: a slab top on 4 box legs, in [-0.5, 0.5]³."""
    x = (np.arange(R) + 0.5) / R - 0.5
    P = np.stack(np.meshgrid(x, x, x, indexing="ij"), axis=-1)

    def box(c, h):
        q = np.abs(P - c) - h
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)

    w, dpt, top = rng.uniform(0.25, 0.4), rng.uniform(0.2, 0.4), rng.uniform(0.0, 0.2)
    th, leg = rng.uniform(0.04, 0.08), rng.uniform(0.03, 0.06)
    f = box(np.array([0, 0, top]), np.array([w, dpt, th]))
    h = (top + 0.4) / 2
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = np.array([sx * (w - leg), sy * (dpt - leg), top - h])
            f = np.minimum(f, box(c, np.array([leg, leg, h])))
    return f.astype(np.float32)


def make_synthetic_artifact(
    root: str | Path,
    n_fit: int = 64,
    n_heldout: int = 16,
    coeff_shape: tuple[int, int, int] = (8, 8, 8),
    rank: int | None = None,
    basis: str = "svd",
    seed: int = 0,
    limiter: str = "tanh",
    resolution: int = 16,
    n_projected: int = 0,
    categories: Sequence[str] | None = None,
) -> SpectralArtifact:
    """Write and load a synthetic artifact at `root`. rank defaults to min(n_fit, m).

    categories: with names, every split's row i gets label i mod K (meta.json's "categories" and
    "labels", as prepare writes them); None: an artifact without labels (one implicit category).

    Splits: n_fit fit rows, n_projected projected rows, and n_heldout rows in EACH of the
    validation and the test split (ids "fit_00000", "projected_…", "validation_…", "test_…";
    "table_…" for basis="shapes"). coeff_shape applies to "svd" and "random"; "shapes" uses
    `resolution` (R) instead.
    """
    if basis == "shapes":
        return _shapes_artifact(Path(root), n_fit, n_heldout, resolution, rank, seed, limiter, n_projected)
    rng = np.random.default_rng(seed)
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    m = int(np.prod(coeff_shape))
    r = min(n_fit, m) if rank is None else int(rank)
    meta = {"coeff_shape": list(coeff_shape), "limiter": limiter, "synthetic": basis, "seed": seed, "max_rank": r}
    ids = [f"fit_{i:05d}" for i in range(n_fit)]
    sizes = {"projected": n_projected, "validation": n_heldout, "test": n_heldout}
    if categories:
        meta["categories"] = list(categories)
        meta["labels"] = {name: [i % len(categories) for i in range(k)] for name, k in {"fit": n_fit, **sizes}.items()}
    split_ids = {name: [f"{name}_{i:05d}" for i in range(k)] for name, k in sizes.items()}
    n_other = sum(sizes.values())
    if basis == "svd":
        k = min(r, n_fit)
        spectrum = np.geomspace(10.0, 0.05, k)
        Z = rng.standard_normal((n_fit + n_other, k)) * spectrum
        W, _ = np.linalg.qr(rng.standard_normal((m, k)))
        X = Z @ W.T + 0.3 * np.sin(np.arange(m) / 7.0)  # a shared mean field, like the limiter's offset
        fit = fit_spectral_basis(X[:n_fit], max_rank=r, progress=False)
        return save_artifact(root, fit, ids, meta, _split_rows(project(X[n_fit:], fit.basis), split_ids))
    if basis != "random":
        raise ValueError(f"basis must be 'svd', 'shapes' or 'random', got {basis!r}")
    sigma = np.geomspace(100.0, 0.1, r)
    U, _ = np.linalg.qr(rng.standard_normal((n_fit, r)))
    features = U * sigma
    others = rng.standard_normal((n_other, r)) * sigma / np.sqrt(n_fit)
    V = np.lib.format.open_memmap(root / "basis.npy", mode="w+", dtype=np.float32, shape=(m, r))
    _orthonormal(m, r, rng, V)
    V.flush()
    fit = SpectralBasis(features=features, singular_values=sigma, basis=np.load(root / "basis.npy", mmap_mode="r"))
    del V
    return save_artifact(root, fit, ids, meta, _split_rows(others, split_ids))


def _split_rows(alpha: np.ndarray, split_ids: dict[str, list[str]]) -> dict[str, tuple[np.ndarray, list[str]]]:
    """Consecutive rows of alpha for each split of split_ids, in its order."""
    out, start = {}, 0
    for name, lst in split_ids.items():
        out[name] = (alpha[start : start + len(lst)], lst)
        start += len(lst)
    return out


def _shapes_artifact(root: Path, n_fit: int, n_heldout: int, R: int, rank: int | None, seed: int, limiter: str,
                     n_projected: int = 0) -> SpectralArtifact:

    rng = np.random.default_rng(seed)
    settings = {"resolution": R, "pad": 0.05, "limiter": limiter, "tanh_scale": 1.0, "clip_value": 0.1,
                "wavelet": "coif1", "wavelet_mode": "symmetric", "version": 1}
    shape = lowpass_shape(R, "coif1", "symmetric")
    n_other = n_projected + 2 * n_heldout
    rows = [dwt_lowpass(apply_limiter(_table_sdf(R, rng), limiter), "coif1", "symmetric").reshape(-1)
            for _ in range(n_fit + n_other)]
    X = np.stack(rows).astype(np.float64)
    fit = fit_spectral_basis(X[:n_fit], max_rank=rank, progress=False)
    meta = {"coeff_shape": list(shape), "limiter": limiter, "resolution": R, "row_settings": settings,
            "synthetic": "shapes", "seed": seed, "max_rank": rank}
    ids = [f"table_{i:05d}" for i in range(n_fit)]
    names = [f"table_{i:05d}" for i in range(n_fit, n_fit + n_other)]
    split_ids = {"projected": names[:n_projected], "validation": names[n_projected : n_projected + n_heldout],
                 "test": names[n_projected + n_heldout :]}
    return save_artifact(root, fit, ids, meta, _split_rows(project(X[n_fit:], fit.basis), split_ids))


__all__ = ["make_synthetic_artifact"]


CGAL_TARBALL = "usr/share/doc/libcgal-dev/data.tar.gz"


def cgal_cache_dir(repo_root: str | Path) -> Path:
    """Where tests and benchmarks keep CGAL's data: $SPODIFY_TEST_CACHE or <repo>/.cache/test-data, then cgal/."""
    return Path(os.environ.get("SPODIFY_TEST_CACHE", Path(repo_root) / ".cache" / "test-data")) / "cgal"


def cgal_tarball(cache: str | Path) -> Path | None:
    """CGAL's data.tar.gz: installed, cached under `cache`, or fetched with `apt-get download` (no root install)."""
    cache = Path(cache)
    system = Path("/") / CGAL_TARBALL
    if system.exists():
        return system
    cached = cache / "pkg" / CGAL_TARBALL
    if cached.exists():
        return cached
    if shutil.which("apt-get") is None or shutil.which("dpkg-deb") is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        try:
            subprocess.run(["apt-get", "download", "libcgal-demo"], cwd=tmp, check=True, capture_output=True, timeout=300)
        except (subprocess.SubprocessError, OSError):
            try:  # package lists may be missing on a fresh machine
                subprocess.run(["apt-get", "update", "-qq"], check=True, capture_output=True, timeout=300)
                subprocess.run(["apt-get", "download", "libcgal-demo"], cwd=tmp, check=True, capture_output=True, timeout=300)
            except (subprocess.SubprocessError, OSError):
                return None
        debs = list(Path(tmp).glob("libcgal-demo*.deb"))
        if not debs:
            return None
        (cache / "pkg").mkdir(parents=True, exist_ok=True)
        subprocess.run(["dpkg-deb", "-x", str(debs[0]), str(cache / "pkg")], check=True)
    return cached if cached.exists() else None
