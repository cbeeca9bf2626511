"""Representative selection: Chamfer matrix → diffusion maps → k-means → one mesh per cluster.

The paper (§3.1 "Clustering" and the supplement's "Clustering") fits the basis on n
representatives of the collection instead of all of it:

    candidates ─► surface clouds (P points, unit cube) ─► pairwise Chamfer D (N × N)
               ─► K = exp(−D / ε) ─► diffusion maps (top k eigenpairs) ─► embedding (N × k)
               ─► k-means with n clusters ─► per cluster, the member nearest its centroid

Chamfer distance is PointFlow's (squared nearest-neighbour distances, both directions
summed; `spodify.metrics.pairwise_chamfer`), so D is a squared length and
exp(−D/ε) plays the role of the Gaussian kernel exp(−‖x − y‖²/ε) of Coifman & Lafon.

Bandwidth rule (the paper states none): ε = median over shapes of the distance to the
7-th nearest other shape ("knn", default; Zelnik-Manor & Perona's local scale taken as
one global ε), or ε = median of all nonzero off-diagonal distances ("median"). Both are
scale-free. The global median is a between-family distance in a mixed collection and
blurs close families together (docs/selection.md has the measurements).

Diffusion maps (Coifman & Lafon 2006), as implemented in `diffusion_maps`:
    1. α-normalisation (α = 1 removes the sampling density):
         q_i = Σ_j K_ij,   K⁽α⁾_ij = K_ij / (q_i^α q_j^α)
    2. Markov matrix P = diag(d)⁻¹ K⁽α⁾ with d_i = Σ_j K⁽α⁾_ij
    3. symmetric conjugate A = diag(d)^{-½} K⁽α⁾ diag(d)^{-½} (same eigenvalues as P), solved with
       `scipy.linalg.eigh` for the top k + 1 eigenpairs only: A φ = λ φ
    4. right eigenvectors of P: ψ_k = φ_k / φ_0 (so ψ_0 ≡ 1, the trivial one, dropped;
       Σ_i π_i ψ_k(i)² = 1 with π = d / Σ d the stationary distribution)
    5. coordinates Ψ_t(i) = (λ_1^t ψ_1(i), …, λ_k^t ψ_k(i)), t = 1
The paper keeps the top 64 eigenpairs; here k = 64 non-trivial ones (k = N − 1 when
N ≤ 64). The dense scipy route suits N ≤ a few thousand (the eigen-solve is O(N³) but a
fraction of the Chamfer cost); why not a diffusion-maps library: docs/selection.md.

Caching (everything a rerun needs is on disk, default root `<store>/selection/`):
    clouds/<P>/<key>.npy        one surface cloud per store key (float32, P × 3)
    chamfer/<digest>.npy        the N × N matrix for an ordered list of keys
    chamfer/<content>.npy, .parts/   the Chamfer engine's own cache (`spodify.metrics.pairwise_chamfer`,
                                keyed by the clouds' bytes): its finished tiles make an N² computation
                                resumable, a killed run redoes at most the tiles in flight
`select_representatives` returns a `Selection` record; `spodify.pipeline.prepare` writes it
to `<art_dir>/selection.json` (and reuses it when its inputs match) with
`<art_dir>/diffusion_map.png` (spodify.viz.pictures).
"""

from __future__ import annotations

import hashlib
import json
import logging
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import scipy.linalg
from tqdm.auto import tqdm

from spodify.config import DataConfig
from spodify.io import atomic_save_npy
from spodify.timing import Stopwatch

log = logging.getLogger(__name__)

# Bump when the selection's numerics change: cached selection.json files are then recomputed.
SELECTION_VERSION = 1
# Bump when the cloud sampling changes: cached clouds and Chamfer matrices are then recomputed.
CLOUD_VERSION = 1
DEFAULT_POINTS = DataConfig.select_points  # data.select_points, data.select_eigenpairs: the schema's defaults
DEFAULT_EIGENPAIRS = DataConfig.select_eigenpairs
DEFAULT_KNN = 7

__all__ = [
    "ClusterSelection",
    "DiffusionMap",
    "chamfer_matrix",
    "cloud_seed",
    "cluster_selection",
    "diffusion_maps",
    "kmeans_representatives",
    "bandwidth",
    "knn_bandwidth",
    "median_bandwidth",
    "Selection",
    "select_representatives",
    "selection_inputs",
    "surface_clouds",
]


# --------------------------------------------------------------------------- #
# surface clouds and the Chamfer matrix
# --------------------------------------------------------------------------- #
def cloud_seed(key: str) -> int:
    """Sampling seed of a shape: a function of its store key only (not of list position)."""
    return int(hashlib.sha256(f"cloud:{CLOUD_VERSION}:{key}".encode()).hexdigest()[:15], 16)


def surface_clouds(
    keys: Sequence[str],
    load_mesh: Callable[[int], "object"],
    n_points: int = DEFAULT_POINTS,
    cache_dir: str | Path | None = None,
    progress: bool = True,
) -> np.ndarray:
    """(N, P, 3) float32 clouds, area-uniform on each surface, normalised to the unit cube.

    `load_mesh(i)` returns the trimesh of `keys[i]`; it is called only for clouds not yet
    in `cache_dir/<P>/<key>.npy`. Shape i is sampled with seed `cloud_seed(keys[i])`, so
    its cloud does not depend on the other shapes or their order.
    """
    from spodify import metrics  # torch: the encoder imports this module and loads no torch

    out = np.empty((len(keys), n_points, 3), dtype=np.float32)
    root = Path(cache_dir) / str(n_points) if cache_dir is not None else None
    for i, key in enumerate(tqdm(keys, desc="selection: clouds", unit="mesh", disable=not progress)):
        path = root / key[:2] / f"{key}.npy" if root is not None else None
        if path is not None and path.exists():
            out[i] = np.load(path)
            continue
        out[i] = metrics.meshes_to_pointclouds([load_mesh(i)], n_points, seed=cloud_seed(key), normalization="unit_cube", progress=False)[0]
        if path is not None:
            atomic_save_npy(path, out[i])
    return out


def _matrix_digest(keys: Sequence[str], n_points: int) -> str:
    return hashlib.sha256(json.dumps(["chamfer", CLOUD_VERSION, n_points, list(keys)]).encode()).hexdigest()[:24]


def chamfer_matrix(
    clouds: np.ndarray | Callable[[], np.ndarray],
    keys: Sequence[str],
    cache_dir: str | Path | None = None,
    n_points: int | None = None,
    device=None,
    progress: bool = True,
) -> tuple[np.ndarray, bool]:
    """Symmetric (N, N) Chamfer matrix of the clouds (float64, zero diagonal), and whether it was cached.

    `clouds` may be a function returning the (N, P, 3) array (then give `n_points` = P),
    so that a cached matrix needs no cloud at all: with `cache_dir` the matrix is stored as
    `<cache_dir>/<digest>.npy`, the digest of the ordered keys and P. The computation is
    `spodify.metrics.pairwise_chamfer`'s, with its resumable tiles (`resume_dir=cache_dir`: every
    finished tile kept in `<content digest>.parts/` until the matrix is whole), so an interrupted
    run resumes; on a CUDA device the batched torch engine computes it in one go.
    """
    from spodify import metrics  # torch, as in surface_clouds
    from spodify.device import resolve_device

    n = len(keys)
    if not callable(clouds):
        n_points = clouds.shape[1]
    final = None
    if cache_dir is not None:
        if n_points is None:
            raise ValueError("n_points is required to cache a matrix of lazily computed clouds")
        final = Path(cache_dir) / f"{_matrix_digest(keys, int(n_points))}.npy"
        if final.exists():
            D = np.load(final)
            if D.shape == (n, n):
                return D, True
    X = clouds() if callable(clouds) else clouds
    if X.shape[0] != n or (n_points is not None and X.shape[1] != n_points):
        raise ValueError(f"clouds of shape {X.shape} for {n} keys and {n_points} points")
    on_gpu = resolve_device(device).type == "cuda"
    D = metrics.pairwise_chamfer(X if on_gpu else metrics.cloud_index(X), device=device, progress=progress,
                                 desc=f"selection: Chamfer {n}x{n}", resume_dir=None if on_gpu else cache_dir)
    if final is not None:
        atomic_save_npy(final, D)
    return D, False


# --------------------------------------------------------------------------- #
# diffusion maps
# --------------------------------------------------------------------------- #
def median_bandwidth(D: np.ndarray) -> float:
    """ε = median of the nonzero off-diagonal entries of D (1.0 if there are none)."""
    D = np.asarray(D, dtype=np.float64)
    off = D[np.triu_indices(D.shape[0], 1)]
    off = off[off > 0]
    return float(np.median(off)) if off.size else 1.0


def knn_bandwidth(D: np.ndarray, k: int = DEFAULT_KNN) -> float:
    """ε = median over points of the distance to their k-th nearest other point (k ≤ N − 1).

    Falls back to `median_bandwidth` when that median is 0 (many duplicates).
    """
    D = np.asarray(D, dtype=np.float64)
    N = D.shape[0]
    k = max(1, min(int(k), N - 1))
    S = np.sort(D + np.diag(np.full(N, np.inf)), axis=1)  # self excluded
    eps = float(np.median(S[:, k - 1]))
    return eps if eps > 0 else median_bandwidth(D)


_RULES = {
    "knn": f"median over shapes of the Chamfer distance to the {DEFAULT_KNN}-th nearest other shape",
    "median": "median of the nonzero off-diagonal Chamfer distances",
}


def bandwidth(D: np.ndarray, rule: str | float = "knn") -> float:
    """The kernel bandwidth ε for D: a number, or the rule "knn" (default) or "median"."""
    if isinstance(rule, str):
        if rule == "knn":
            return knn_bandwidth(D)
        if rule == "median":
            return median_bandwidth(D)
        raise ValueError(f"unknown bandwidth rule {rule!r}; choose knn, median or a number")
    return float(rule)


@dataclass
class DiffusionMap:
    """Diffusion-map embedding of N points.

    coordinates: (N, k) λ_j^t ψ_j for j = 1..k (trivial ψ_0 dropped)
    eigenvalues: (k,) λ_1 ≥ … ≥ λ_k of the Markov matrix P (λ_0 = 1 not included)
    eigenvectors: (N, k) right eigenvectors ψ_j of P, normalised Σ π_i ψ_j(i)² = 1
    epsilon: kernel bandwidth; alpha, t: as in Coifman & Lafon
    """

    coordinates: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    epsilon: float
    alpha: float
    t: float
    trivial_eigenvalue: float


def diffusion_maps(
    D: np.ndarray,
    n_eigenpairs: int = DEFAULT_EIGENPAIRS,
    epsilon: float | str = DataConfig.select_bandwidth,
    alpha: float = 1.0,
    t: float = 1.0,
) -> DiffusionMap:
    """Coifman–Lafon diffusion maps of a distance matrix D (N × N, symmetric, ≥ 0).

    K = exp(−D/ε) (ε a number or a `bandwidth` rule, "knn" or "median"), α-normalised, made a
    Markov matrix P = diag(d)⁻¹ K⁽α⁾; the symmetric conjugate is decomposed with
    `scipy.linalg.eigh` (top min(k, N−1) + 1 pairs). Signs are fixed so that each ψ_j's
    largest-magnitude entry is positive.
    """
    D = np.asarray(D, dtype=np.float64)
    N = D.shape[0]
    if D.ndim != 2 or D.shape != (N, N):
        raise ValueError(f"D must be square, got {D.shape}")
    if N < 2:
        raise ValueError("diffusion maps need at least 2 points")
    if not np.all(np.isfinite(D)) or (D < 0).any():
        raise ValueError("D must be finite and non-negative")
    D = 0.5 * (D + D.T)
    eps = bandwidth(D, epsilon)
    if not eps > 0:
        raise ValueError(f"epsilon must be positive, got {eps}")
    K = np.exp(-D / eps)
    q = K.sum(axis=1)
    K_a = K / np.outer(q**alpha, q**alpha)
    d = K_a.sum(axis=1)
    s = 1.0 / np.sqrt(d)
    A = K_a * np.outer(s, s)
    A = 0.5 * (A + A.T)
    k = min(int(n_eigenpairs), N - 1)
    w, phi = scipy.linalg.eigh(A, subset_by_index=[N - k - 1, N - 1])
    w, phi = w[::-1], phi[:, ::-1]
    psi = phi / phi[:, [0]]  # φ_0 ∝ √d > 0 (Perron–Frobenius); ψ_0 ≡ 1
    psi = psi[:, 1:]
    flip = np.sign(psi[np.abs(psi).argmax(axis=0), np.arange(k)])
    flip[flip == 0] = 1.0
    psi = psi * flip
    lam = w[1:]
    return DiffusionMap(
        coordinates=psi * np.sign(lam) * np.abs(lam) ** t,
        eigenvalues=lam,
        eigenvectors=psi,
        epsilon=eps,
        alpha=alpha,
        t=t,
        trivial_eigenvalue=float(w[0]),
    )


# --------------------------------------------------------------------------- #
# k-means and representatives
# --------------------------------------------------------------------------- #
def kmeans_representatives(embedding: np.ndarray, n: int, seed: int = 0, n_init: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """k-means (scikit-learn, n clusters, `random_state=seed`) and one member per cluster.

    Returns (representatives, labels): `representatives` (n,) candidate indices sorted
    ascending, the member nearest its cluster's centroid (ties: lowest index);
    `labels` (N,) cluster of each point, renumbered so that cluster c is the one of the
    c-th representative. When k-means finds fewer than n distinct clusters (the
    embedding has fewer than n distinct points), the remaining representatives are
    added by farthest-point sampling in the embedding, each as a cluster of its own.
    """
    from sklearn.cluster import KMeans

    Z = np.asarray(embedding, dtype=np.float64)
    N = Z.shape[0]
    if not 1 <= n <= N:
        raise ValueError(f"need 1 <= n <= {N}, got {n}")
    if n == N:
        return np.arange(N), np.arange(N)

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Number of distinct clusters")
        km = KMeans(n_clusters=n, n_init=n_init, random_state=seed).fit(Z)
    labels = km.labels_.astype(np.int64)
    reps = []
    for c in np.unique(labels):
        members = np.flatnonzero(labels == c)
        dist = np.linalg.norm(Z[members] - km.cluster_centers_[c], axis=1)
        reps.append(int(members[np.argmin(dist)]))  # argmin takes the first (lowest index) tie
    # fewer clusters than asked for: farthest points become singleton clusters
    while len(reps) < n:
        far = np.min(np.linalg.norm(Z[:, None, :] - Z[reps][None, :, :], axis=2), axis=1)
        far[reps] = -np.inf
        new = int(np.argmax(far))
        labels = labels.copy()
        labels[new] = labels.max() + 1
        reps.append(new)
    reps = np.array(sorted(reps))
    renumber = {int(labels[r]): c for c, r in enumerate(reps)}
    labels = np.array([renumber[int(lab)] for lab in labels])
    return reps, labels


@dataclass
class ClusterSelection:
    """Result of `cluster_selection` on N candidates."""

    representatives: np.ndarray  # (n,) candidate indices, ascending
    labels: np.ndarray  # (N,) cluster of each candidate; cluster c ↔ representatives[c]
    dmap: DiffusionMap
    seed: int = 0  # k-means' random_state

    @property
    def cluster_sizes(self) -> np.ndarray:
        return np.bincount(self.labels, minlength=len(self.representatives))


def cluster_selection(
    D: np.ndarray,
    n: int,
    seed: int = 0,
    n_eigenpairs: int = DEFAULT_EIGENPAIRS,
    epsilon: float | str = DataConfig.select_bandwidth,
    n_init: int = 10,
) -> ClusterSelection:
    """Diffusion maps of D, then k-means with n clusters and one representative each."""
    dmap = diffusion_maps(D, n_eigenpairs=n_eigenpairs, epsilon=epsilon)
    reps, labels = kmeans_representatives(dmap.coordinates, n, seed=seed, n_init=n_init)
    return ClusterSelection(representatives=reps, labels=labels, dmap=dmap, seed=seed)


# --------------------------------------------------------------------------- #
# the whole selection, as a record (spodify.pipeline.prepare writes it and its picture)
# --------------------------------------------------------------------------- #
def selection_inputs(keys: Sequence[str], n: int, seed: int, n_points: int, n_eigenpairs: int, epsilon: float | str) -> tuple[dict, str]:
    """What a selection depends on, and its digest (a cached selection is reused only when it matches)."""
    inputs = {
        "version": SELECTION_VERSION,
        "cloud_version": CLOUD_VERSION,
        "keys": list(keys),
        "n": n,
        "seed": seed,
        "n_points": n_points,
        "n_eigenpairs": n_eigenpairs,
        "bandwidth": epsilon,
    }
    return inputs, hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class Selection:
    """The representatives of N candidates and how they were found (`select_representatives`)."""

    ids: list[str]  # the chosen candidates, in candidates' order; cluster c is represented by ids[c]
    candidates: list[str]
    result: ClusterSelection
    n_points: int
    epsilon_rule: str | float
    chamfer_cached: bool
    chamfer_matrix: str | None
    timing: dict[str, float]
    inputs_digest: str

    def to_json(self) -> dict:
        """The record written as selection.json."""
        dmap, rule = self.result.dmap, self.epsilon_rule
        return {
            "ids": self.ids,
            "cluster_sizes": self.result.cluster_sizes.tolist(),  # aligned with ids
            "candidates": self.candidates,
            "labels": self.result.labels.tolist(),  # aligned with candidates
            "representative_index": self.result.representatives.tolist(),
            "embedding": np.round(dmap.coordinates, 8).tolist(),
            "epsilon": dmap.epsilon,
            "bandwidth_rule": _RULES.get(rule, "given") if isinstance(rule, str) else "given",
            "eigenvalues": dmap.eigenvalues.tolist(),
            "trivial_eigenvalue": dmap.trivial_eigenvalue,
            "alpha": dmap.alpha,
            "t": dmap.t,
            "n": len(self.ids),
            "seed": self.result.seed,
            "n_points": self.n_points,
            "n_eigenpairs": int(dmap.eigenvalues.shape[0]),
            "chamfer": "PointFlow CD (squared NN distances, both directions summed), unit-cube clouds",
            "chamfer_cached": self.chamfer_cached,
            "chamfer_matrix": self.chamfer_matrix,
            "timing": self.timing,
            "inputs_digest": self.inputs_digest,
        }


def select_representatives(
    candidates: Sequence[str],
    keys: Sequence[str],
    load_mesh: Callable[[int], "object"],
    n: int,
    seed: int = 0,
    n_points: int = DEFAULT_POINTS,
    n_eigenpairs: int = DEFAULT_EIGENPAIRS,
    epsilon: float | str = DataConfig.select_bandwidth,
    cache_dir: str | Path | None = None,
    device=None,
    progress: bool = True,
) -> Selection:
    """n representatives of the candidates (ids, with store keys `keys`), in candidates' order.

    `load_mesh(i)` returns candidate i's trimesh (called only for clouds not yet cached);
    clouds and the Chamfer matrix are cached under `cache_dir` (clouds/, chamfer/) keyed by
    the keys; k-means uses `random_state=seed`. Needs 1 <= n < len(candidates).
    """
    if not 1 <= n < len(candidates):
        raise ValueError(f"need 1 <= n < {len(candidates)} representatives, got {n}")
    root = Path(cache_dir) if cache_dir is not None else None
    watch = Stopwatch()
    with watch.step("chamfer_total_s"):  # clouds (if not cached) and the matrix
        D, cached = _candidate_chamfer(keys, load_mesh, n_points, root, device, progress, watch)
    with watch.step("diffusion_maps_s"):
        dmap = diffusion_maps(D, n_eigenpairs=n_eigenpairs, epsilon=epsilon)
    with watch.step("kmeans_s"):
        reps, labels = kmeans_representatives(dmap.coordinates, n, seed=seed)
    timing = watch.finish()
    _, digest = selection_inputs(keys, n, seed, n_points, n_eigenpairs, epsilon)
    log.info("selection: %d of %d candidates in %.1f s (%s)", n, len(candidates), timing["total_s"], timing)
    return Selection(
        ids=[candidates[i] for i in reps],
        candidates=list(candidates),
        result=ClusterSelection(representatives=reps, labels=labels, dmap=dmap, seed=seed),
        n_points=n_points,
        epsilon_rule=epsilon,
        chamfer_cached=cached,
        chamfer_matrix=str(root / "chamfer" / f"{_matrix_digest(keys, n_points)}.npy") if root else None,
        timing=timing,
        inputs_digest=digest,
    )


def _candidate_chamfer(keys: Sequence[str], load_mesh: Callable[[int], "object"], n_points: int, root: Path | None,
                       device, progress: bool, watch: Stopwatch) -> tuple[np.ndarray, bool]:
    """The candidates' Chamfer matrix, cached under root/chamfer; their clouds (root/clouds) only if it is not."""

    def clouds() -> np.ndarray:
        with watch.step("clouds_s"):
            return surface_clouds(keys, load_mesh, n_points, cache_dir=root / "clouds" if root else None, progress=progress)

    return chamfer_matrix(clouds, keys, cache_dir=root / "chamfer" if root else None, n_points=n_points, device=device,
                          progress=progress)
