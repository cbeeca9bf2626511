"""Generation metrics of the paper (MMD, COV, 1-NNA, JSD) and shape novelty.

Every definition follows PointFlow's ``metrics/evaluation_metrics.py``
(github.com/stevenygd/PointFlow); the function named in brackets is the one matched.

Notation: ``N`` samples ``S``, ``M`` references ``R``, ``P`` points per cloud,
``D_sr[i, j] = CD(S_i, R_j)`` (see :mod:`spodify.metrics.chamfer`).

* **MMD** [``lgan_mmd_cov``: ``min_val, _ = torch.min(all_dist, dim=0); mmd =
  min_val.mean()`` on the ``(N_sample, N_ref)`` matrix]: for each reference the CD to
  its closest sample, averaged over references. ``mmd_cd`` is that value × 10³ (the
  paper's tables), ``mmd_cd_raw`` the unscaled value (squared length units).
* **COV** [``lgan_mmd_cov``: ``min_idx = argmin over dim 1; cov =
  len(unique(min_idx)) / N_ref``]: assign every sample to its nearest reference; the
  share of references that received at least one sample, in %. Ties (a sample
  equidistant to several references) go to the lowest reference index.
* **1-NNA** [``knn(Mxx=M_rr, Mxy=M_rs, Myy=M_ss, k=1)`` as called in
  ``compute_all_metrics``]: joint ``(M + N)²`` matrix ordered references first
  (label 1) then samples (label 0), diagonal set to +inf (leave-one-out), each cloud
  predicted with the label of its nearest other cloud (PointFlow takes ``topk(1,
  dim=0, largest=False)`` per column; with k = 1 its ``count >= k/2`` vote is exactly
  "label of the nearest"); accuracy = share of correct predictions, in %. 50 % is
  ideal; 0 % means every sample sits on top of a reference (memorisation); 100 %
  means the sets are separable. Ties: PointFlow's ``torch.topk`` tie-breaking is
  unspecified (measured: CPU ``topk`` returns different tied indices for different
  sizes); we take the lowest joint index, i.e. a reference wins a tie against a
  sample. The matrix path (``generation_metrics(method="matrix")``, the torch
  engine's) computes only the N×M block and the two symmetric blocks (upper
  triangles); the N×M block is shared with MMD/COV. The default on the CPU kdtree
  engine (``method="nn"``) needs only the minima: four exact nearest-neighbour searches
  with a lower bound that prunes most pairs (:func:`_nn_metrics`), the same values and
  the same tie rules.
* **JSD** [``jsd_between_point_cloud_sets`` → ``entropy_of_occupancy_grid(...)[1]``
  → ``jensen_shannon_divergence``]: a ``28³`` grid of cell centres
  ``i / 27 - 0.5`` (``unit_cube_grid_point_cloud``) restricted to ``|c| <= 0.5``
  (``clip_sphere=True``); every point of every cloud is assigned to its nearest
  retained centre (points outside the sphere are *not* dropped, they snap to the
  nearest retained cell); per-cell counts of **all points** (PointFlow's
  ``grid_counters``, incremented once per point; the once-per-cloud
  ``grid_bernoulli_rvars`` only feed the entropy value PointFlow discards) are
  normalised to two distributions and ``JSD = H(M) - (H(P) + H(Q)) / 2`` with
  ``M = (P + Q) / 2`` and entropies in **base 2** (``scipy.stats.entropy(..., base=2)``),
  so JSD is in bits, in ``[0, 1]``: 0 for equal histograms, 1 for disjoint ones. The
  grid spans ``[-0.5, 0.5]³``, the paper's unit-cube normalisation.
* **EMD** (optional, ``emd=True``; the auction solver by default): see
  :func:`spodify.metrics.chamfer.pairwise_emd`; MMD/COV/1-NNA
  are computed from the EMD matrices by the same rules. ``mmd_emd`` is unscaled.
"""

from __future__ import annotations

import os
from typing import Any, Literal

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.stats import entropy

from spodify.device import resolve_device

from .chamfer import (
    ArrayLike,
    CloudIndex,
    _as_clouds,
    _to_f64,
    cloud_index,
    nearest_chamfer,
    pairwise_chamfer,
    pairwise_emd,
)

__all__ = [
    "mmd_cov",
    "one_nn_accuracy",
    "metrics_from_distances",
    "occupancy_grid",
    "occupancy_counts",
    "jsd_between_point_cloud_sets",
    "generation_metrics",
    "novelty",
]


def mmd_cov(d_sr: np.ndarray) -> tuple[float, float, np.ndarray]:
    """MMD and COV from the sample × reference distance matrix.

    Args:
        d_sr: ``(N, M)`` distances, ``d_sr[i, j] = d(sample_i, reference_j)``.

    Returns:
        ``(mmd_raw, cov_fraction, nearest_reference)``: the mean over references of the
        minimum over samples (unscaled); the share (0..1) of references that are the
        nearest reference of at least one sample; and ``(N,)`` int64 indices of each
        sample's nearest reference (lowest index on ties).
    """
    d = np.asarray(d_sr, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"d_sr must be a non-empty (N, M) matrix, got shape {d.shape}")
    mmd = float(d.min(axis=0).mean())
    nearest = d.argmin(axis=1).astype(np.int64)
    cov = len(np.unique(nearest)) / d.shape[1]
    return mmd, cov, nearest


def one_nn_accuracy(d_ss: np.ndarray, d_sr: np.ndarray, d_rr: np.ndarray) -> dict[str, float]:
    """Leave-one-out 1-nearest-neighbour accuracy over the joint set (PointFlow ``knn``, k=1).

    Args:
        d_ss: ``(N, N)`` sample-sample distances (diagonal ignored).
        d_sr: ``(N, M)`` sample-reference distances.
        d_rr: ``(M, M)`` reference-reference distances (diagonal ignored).

    Returns:
        ``{"acc": %, "acc_ref": %, "acc_sample": %}``: overall accuracy and the
        accuracy restricted to references (PointFlow's ``acc_t``) and to samples
        (``acc_f``), all in percent.
    """
    d_ss, d_sr, d_rr = (np.asarray(a, dtype=np.float64) for a in (d_ss, d_sr, d_rr))
    n, m = d_sr.shape
    if d_ss.shape != (n, n) or d_rr.shape != (m, m):
        raise ValueError(f"inconsistent shapes {d_ss.shape}, {d_sr.shape}, {d_rr.shape}")
    if n + m < 2:
        raise ValueError("1-NNA needs at least two clouds")
    joint = np.block([[d_rr, d_sr.T], [d_sr, d_ss]])  # references first, as PointFlow
    np.fill_diagonal(joint, np.inf)
    nearest = joint.argmin(axis=0)  # per column, like topk(1, dim=0); first index on ties
    label = np.concatenate([np.ones(m, dtype=bool), np.zeros(n, dtype=bool)])
    correct = label[nearest] == label
    return {
        "acc": 100.0 * float(correct.mean()),
        "acc_ref": 100.0 * float(correct[:m].mean()),
        "acc_sample": 100.0 * float(correct[m:].mean()) if n else float("nan"),
    }


def metrics_from_distances(
    d_ss: np.ndarray, d_sr: np.ndarray, d_rr: np.ndarray, name: str = "cd", mmd_scale: float = 1e3
) -> dict[str, float]:
    """MMD / COV / 1-NNA from precomputed matrices, keyed ``mmd_<name>``, etc.

    Returns:
        ``mmd_<name>`` (× ``mmd_scale``), ``mmd_<name>_raw``, ``cov_<name>`` (%),
        ``nna_<name>`` (%), ``nna_<name>_acc_ref`` (%), ``nna_<name>_acc_sample`` (%).
    """
    mmd, cov, _ = mmd_cov(d_sr)
    nna = one_nn_accuracy(d_ss, d_sr, d_rr)
    return {
        f"mmd_{name}": mmd * mmd_scale,
        f"mmd_{name}_raw": mmd,
        f"cov_{name}": 100.0 * cov,
        f"nna_{name}": nna["acc"],
        f"nna_{name}_acc_ref": nna["acc_ref"],
        f"nna_{name}_acc_sample": nna["acc_sample"],
    }


def occupancy_grid(resolution: int = 28) -> np.ndarray:
    """Cell centres of PointFlow's JSD grid (``unit_cube_grid_point_cloud(res, True)``).

    Returns:
        ``(G, 3)`` float32 centres ``i / (res - 1) - 0.5`` with norm <= 0.5, in
        C order of ``(i, j, k)`` (G = 10 144 for res = 28).
    """
    if resolution < 2:
        raise ValueError("resolution must be >= 2")
    axis = np.arange(resolution, dtype=np.float64) * (1.0 / float(resolution - 1)) - 0.5
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).astype(np.float32).reshape(-1, 3)
    return grid[np.linalg.norm(grid, axis=1) <= 0.5]


def occupancy_counts(pcs: ArrayLike, resolution: int = 28, batch_points: int = 2**20) -> np.ndarray:
    """Per-cell counts of all points of all clouds on :func:`occupancy_grid`.

    Args:
        pcs: ``(N, P, 3)`` clouds, expected inside the radius-0.5 ball / unit cube.
        resolution: grid resolution.
        batch_points: points per nearest-neighbour query (bounds memory).

    Returns:
        ``(G,)`` int64 counts summing to ``N * P``.
    """
    x = _as_clouds(pcs, "pcs").cpu().double().numpy().reshape(-1, 3)
    grid = occupancy_grid(resolution)
    tree = cKDTree(grid.astype(np.float64))
    counts = np.zeros(len(grid), dtype=np.int64)
    for s in range(0, len(x), batch_points):
        _, idx = tree.query(x[s : s + batch_points], k=1)
        counts += np.bincount(idx, minlength=len(grid))
    return counts


def jsd_between_point_cloud_sets(samples: ArrayLike, references: ArrayLike, resolution: int = 28) -> float:
    """Jensen-Shannon divergence (bits) between the two sets' occupancy histograms.

    See the module docstring for the exact definition (PointFlow's
    ``jsd_between_point_cloud_sets``).

    Args:
        samples: ``(N, P, 3)``; references: ``(M, Q, 3)``.
        resolution: grid resolution (28 in the paper / PointFlow).

    Returns:
        JSD in ``[0, 1]`` (base-2 logarithms), clamped at 0 against rounding.
    """
    p = occupancy_counts(samples, resolution).astype(np.float64)
    q = occupancy_counts(references, resolution).astype(np.float64)
    p /= p.sum()
    q /= q.sum()
    jsd = entropy((p + q) / 2.0, base=2) - (entropy(p, base=2) + entropy(q, base=2)) / 2.0
    return max(0.0, float(jsd))


def generation_metrics(
    samples: ArrayLike,
    references: ArrayLike,
    *,
    batch_size: int | None = None,
    device: str | torch.device | None = None,
    progress: bool = True,
    emd: bool = False,
    emd_method: Literal["exact", "auction", "sinkhorn"] = "auction",
    emd_eps: float = 1e-4,
    jsd_resolution: int = 28,
    dtype: torch.dtype = torch.float32,
    return_matrices: bool = False,
    engine: Literal["auto", "kdtree", "torch"] = "auto",
    threads: int | None = None,
    resume_dir: str | os.PathLike[str] | None = None,
    method: Literal["auto", "nn", "matrix"] = "auto",
    return_stats: bool = False,
) -> dict[str, Any]:
    """The paper's generation metrics between generated and reference clouds.

    Args:
        samples: ``(N, P, 3)`` generated clouds; references: ``(M, P, 3)`` test clouds,
            both normalised the same way (paper: unit cube, ``[-0.5, 0.5]³``).
        batch_size, device, dtype, engine, threads, resume_dir: forwarded to
            :func:`pairwise_chamfer` (the kdtree engine indexes each set once for all
            three matrices).
        progress: tqdm bars for the three distance matrices.
        emd: also compute MMD/COV/1-NNA with EMD (off by default: far slower than
            Chamfer per pair, see docs/performance.md). ``emd_method``: ``"auction"``
            (default; at most ``emd_eps`` above the exact EMD), ``"exact"`` (scipy's
            assignment) or ``"sinkhorn"`` (biased); see :func:`pairwise_emd`. The
            auction runs on ``threads`` worker threads.
        jsd_resolution: JSD grid resolution.
        return_matrices: add ``"d_sr"``, ``"d_ss"``, ``"d_rr"`` (and ``*_emd``) arrays
            (implies ``method="matrix"`` unless ``method="nn"`` is asked for, an error).
        method: how the Chamfer MMD / COV / 1-NNA are found. ``"nn"``: four exact
            nearest-neighbour searches (:func:`nearest_chamfer`, kdtree engine): R -> S
            (MMD; a reference's 1-NNA), S -> R (COV; a sample's 1-NNA), S -> S and
            R -> R leave-one-out; most pairs are pruned by the grid lower bound, and
            R -> R, which does not depend on the samples, is kept in ``resume_dir`` by
            content, so generators scored against the same references compute it once.
            ``"matrix"``: the three matrices S x R, S x S, R x R. ``"auto"``: ``"nn"`` on
            the kdtree engine, ``"matrix"`` on the torch engine or with
            ``return_matrices``. Both give the same values (the same CDs bit for bit, the
            same tie rules: see :func:`_nn_metrics`).
        return_stats: with ``method="nn"``, add ``"cd_search"``: per search
            (``"s->r"``, ``"r->s"``, ``"s->s"``, ``"r->r"``) the dict of its
            :class:`NearestStats` (pairs computed, pruned, ...).

    Returns:
        dict with ``mmd_cd`` (× 10³), ``mmd_cd_raw``, ``cov_cd`` (%), ``nna_cd`` (%),
        ``nna_cd_acc_ref`` / ``nna_cd_acc_sample`` (%), ``jsd`` (bits), ``N``, ``M``,
        ``P``; with ``emd=True`` also ``mmd_emd`` (unscaled, length units),
        ``mmd_emd_raw``, ``cov_emd``, ``nna_emd``, ...
    """
    s = _as_clouds(samples, "samples")
    r = _as_clouds(references, "references")
    if s.shape[1] != r.shape[1]:
        raise ValueError(f"samples have {s.shape[1]} points per cloud, references {r.shape[1]}")
    kw = dict(batch_size=batch_size, device=device, progress=progress, dtype=dtype, engine=engine,
              threads=threads, resume_dir=resume_dir)
    if method not in ("auto", "nn", "matrix"):
        raise ValueError(f"unknown method {method!r}; choose auto, nn or matrix")
    torch_engine = engine == "torch" or (engine == "auto" and resolve_device(device).type == "cuda")
    if method == "nn" and (torch_engine or return_matrices):
        raise ValueError("method='nn' needs the kdtree engine and computes no matrices (return_matrices)")
    if method == "auto":
        method = "matrix" if torch_engine or return_matrices else "nn"
    cs, cr = _chamfer_inputs(s, r, engine, device, threads)
    if method == "nn":
        if dtype == torch.float64:  # float64 distances, as pairwise_chamfer(dtype=float64) computes them
            cs, cr = _to_f64(cs), _to_f64(cr)
        out, search = _nn_metrics(cs, cr, threads=threads, progress=progress, resume_dir=resume_dir)
        if return_stats:
            out["cd_search"] = search
    else:
        d_sr = pairwise_chamfer(cs, cr, desc="CD samples x refs", **kw)
        d_ss = pairwise_chamfer(cs, desc="CD samples x samples", **kw)
        d_rr = pairwise_chamfer(cr, desc="CD refs x refs", **kw)
        out = metrics_from_distances(d_ss, d_sr, d_rr, "cd", 1e3)
    out["jsd"] = jsd_between_point_cloud_sets(s, r, jsd_resolution)
    out.update({"N": int(s.shape[0]), "M": int(r.shape[0]), "P": int(s.shape[1])})
    if return_matrices:
        out.update({"d_sr": d_sr, "d_ss": d_ss, "d_rr": d_rr})
    if emd:
        ekw = dict(method=emd_method, eps=emd_eps, threads=threads, progress=progress)
        e_sr = pairwise_emd(s, r, desc="EMD samples x refs", **ekw)
        e_ss = pairwise_emd(s, desc="EMD samples x samples", **ekw)
        e_rr = pairwise_emd(r, desc="EMD refs x refs", **ekw)
        out.update(metrics_from_distances(e_ss, e_sr, e_rr, "emd", 1.0))
        out["emd_method"] = emd_method
        if emd_method == "auction":
            out["emd_eps"] = float(emd_eps)
        if return_matrices:
            out.update({"d_sr_emd": e_sr, "d_ss_emd": e_ss, "d_rr_emd": e_rr})
    return out


def _nn_metrics(cs: CloudIndex, cr: CloudIndex, *, threads: int | None, progress: bool,
                resume_dir: str | os.PathLike[str] | None) -> tuple[dict[str, float], dict[str, dict]]:
    """MMD / COV / 1-NNA (Chamfer) from nearest-neighbour searches, equal to
    :func:`metrics_from_distances` on the three matrices.

    With ``rs[j] = min_i D_sr[i, j]``, ``sr[i], nr[i] = min / argmin_j D_sr[i, j]`` (lowest j
    on ties), ``ss[i] = min_{k != i} D_ss[i, k]``, ``rr[j] = min_{k != j} D_rr[j, k]``
    (``inf`` with no other cloud): MMD = mean(rs); COV = |unique(nr)| / M (the matrix
    path's ``argmin(axis=1)``); 1-NNA: a reference's column of the joint matrix
    (references first) has its references' minimum ``rr[j]`` at joint indices below all
    samples, so its argmin (lowest joint index on ties) is a reference, i.e. correct, iff
    ``rr[j] <= rs[j]``; a sample's column has references first too, so it is correct
    (a sample) iff ``ss[i] < sr[i]``. Only the minima enter, and the searches return the
    matrices' minima bit for bit (``CD(A, B)`` and ``CD(B, A)`` are the same float: the two
    directions' means are added in either order).

    Returns:
        ``(metrics keyed as metrics_from_distances(..., "cd", 1e3), stats per search)``.
    """
    kw = dict(threads=threads, progress=progress, return_stats=True)
    rs, _, st_rs = nearest_chamfer(cr, cs, desc="CD refs -> samples (nearest)", resume_dir=resume_dir, **kw)
    sr, nr, st_sr = nearest_chamfer(cs, cr, desc="CD samples -> refs (nearest)", resume_dir=resume_dir, **kw)
    ss, _, st_ss = nearest_chamfer(cs, cs, exclude_self=True, desc="CD samples -> samples (nearest)",
                                   resume_dir=resume_dir, **kw)
    # the references' own search, kept by content in resume_dir: computed once per reference set
    rr, _, st_rr = nearest_chamfer(cr, cr, exclude_self=True, desc="CD refs -> refs (nearest)", resume_dir=resume_dir,
                                   **kw)
    n, m = len(cs), len(cr)
    if n + m < 2:
        raise ValueError("1-NNA needs at least two clouds")
    mmd = float(rs.mean())
    cov = len(np.unique(nr)) / m
    ok_ref = rr <= rs
    ok_sample = ss < sr
    acc = 100.0 * float((ok_ref.sum() + ok_sample.sum()) / (n + m))
    out = {
        "mmd_cd": mmd * 1e3,
        "mmd_cd_raw": mmd,
        "cov_cd": 100.0 * cov,
        "nna_cd": acc,
        "nna_cd_acc_ref": 100.0 * float(ok_ref.mean()),
        "nna_cd_acc_sample": 100.0 * float(ok_sample.mean()) if n else float("nan"),
    }
    search = {"r->s": st_rs.as_dict(), "s->r": st_sr.as_dict(), "s->s": st_ss.as_dict(), "r->r": st_rr.as_dict()}
    return out, search


def _chamfer_inputs(a: torch.Tensor, b: torch.Tensor, engine: str, device, threads: int | None = None) -> tuple:
    """The clouds themselves for the torch engine; their k-d indexes (built once, used
    by several matrices) for the kdtree engine."""
    if engine == "torch" or (engine == "auto" and resolve_device(device).type == "cuda"):
        return a, b
    return cloud_index(a, threads), cloud_index(b, threads)


def novelty(
    sample_pcs: ArrayLike,
    train_pcs: ArrayLike,
    *,
    batch_size: int | None = None,
    device: str | torch.device | None = None,
    progress: bool = True,
    dtype: torch.dtype = torch.float32,
    engine: Literal["auto", "kdtree", "torch"] = "auto",
    threads: int | None = None,
    resume_dir: str | os.PathLike[str] | None = None,
) -> dict[str, np.ndarray]:
    """Shape novelty (paper Fig. "shape novelty", after MeshGPT): each sample's CD to
    its nearest training shape.

    With the kdtree engine (the CPU default) this is an exact nearest-neighbour search,
    :func:`spodify.metrics.chamfer.nearest_chamfer`: the same distances and indices as
    the argmin of the full ``N x T`` matrix, bit for bit, while most candidates are
    skipped by the grid lower bound (:func:`spodify.metrics.chamfer.chamfer_lower_bound`)
    and most computed pairs stop early (their CD is known to exceed the best so far). The
    torch engine computes the full matrix.

    Args:
        sample_pcs: ``(N, P, 3)``; train_pcs: ``(T, P, 3)``, normalised alike.
        batch_size, device, dtype, engine, threads, resume_dir: see
            :func:`pairwise_chamfer` (kdtree: ``resume_dir`` keeps the finished chunks
            of 8 samples and the result).

    Returns:
        ``{"distances": (N,) float64 CD (squared length units), "indices": (N,) int64
        index of the nearest training shape (lowest index on ties)}``.
    """
    if engine == "kdtree" or (engine == "auto" and resolve_device(device).type != "cuda"):
        if dtype == torch.float64:  # float64 distances, as pairwise_chamfer(dtype=float64) computes them
            sample_pcs, train_pcs = (x if isinstance(x, CloudIndex) else np.asarray(_as_clouds(x, name).cpu().double())
                                     for x, name in ((sample_pcs, "sample_pcs"), (train_pcs, "train_pcs")))
        dist, idx = nearest_chamfer(sample_pcs, train_pcs, threads=threads, progress=progress, resume_dir=resume_dir,
                                    desc="CD samples x train (nearest)")
        return {"distances": dist, "indices": idx}
    d = pairwise_chamfer(sample_pcs, train_pcs, batch_size=batch_size, device=device, progress=progress,
                         dtype=dtype, engine=engine, threads=threads, resume_dir=resume_dir,
                         desc="CD samples x train")
    idx = d.argmin(axis=1).astype(np.int64)
    return {"distances": d[np.arange(len(d)), idx], "indices": idx}
