"""Chamfer (and earth mover's) distances between sets of point clouds.

Chamfer distance, PointFlow's definition (``metrics/evaluation_metrics.py``,
``distChamfer`` + ``_pairwise_EMD_CD_``: ``dl.mean(dim=1) + dr.mean(dim=1)``)::

    CD(A, B) = mean_{a in A} min_{b in B} |a - b|^2  +  mean_{b in B} min_{a in A} |a - b|^2

with *squared* Euclidean distances, summed over the two directions (not averaged).
Units: squared length. point-cloud-utils' ``chamfer_distance`` is a different
quantity (plain, not squared, distances).

Two engines (``pairwise_chamfer(engine=...)``, ``"auto"``: torch on CUDA, kdtree otherwise),
the same nearest neighbours, so the same matrices to float rounding (tests/test_chamfer_engine.py):
**kdtree** (CPU, exact, :mod:`spodify.metrics.nn_kernels`; resumable tiles with ``resume_dir``)
and **torch** (batched brute force, GPU). The grid lower bound (:func:`chamfer_lower_bound`) lets
:func:`nearest_chamfer` skip most pairs with the same results as the matrix's min / argmin.
How each works, its error bounds and timings: docs/performance.md, "How the Chamfer engine works".
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import shutil
import time
from collections import OrderedDict
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from tqdm.auto import tqdm

from spodify.device import resolve_device
from spodify.io import atomic_save_npy

__all__ = ["CloudGrid", "CloudIndex", "NearestStats", "chamfer_distance", "chamfer_lower_bound", "cloud_grid", "cloud_index",
           "default_threads", "nearest_chamfer", "pairwise_chamfer", "pairwise_emd"]

ArrayLike = np.ndarray | torch.Tensor


def _as_clouds(x: ArrayLike, name: str) -> torch.Tensor:
    t = torch.as_tensor(np.ascontiguousarray(x)) if not isinstance(x, torch.Tensor) else x.detach()
    if t.ndim != 3 or t.shape[-1] != 3 or t.shape[0] < 1 or t.shape[1] < 1:
        raise ValueError(f"{name} must have shape (N, P, 3) with N, P >= 1, got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} contains NaN or inf")
    return t


def _left(x: torch.Tensor) -> torch.Tensor:
    """(B, P, 3) -> (B, P, 5): [-2x, 1, |x|^2]."""
    n = (x * x).sum(-1, keepdim=True)
    return torch.cat([-2.0 * x, torch.ones_like(n), n], dim=-1)


def _right_t(y: torch.Tensor) -> torch.Tensor:
    """(B, Q, 3) -> (B, 5, Q): [y, |y|^2, 1] transposed."""
    n = (y * y).sum(-1, keepdim=True)
    return torch.cat([y, n, torch.ones_like(n)], dim=-1).transpose(1, 2).contiguous()


def _chamfer_batch(x: torch.Tensor, y: torch.Tensor, chunk: int) -> torch.Tensor:
    """CD of B pairs: x (B, P, 3), y (B, Q, 3) -> (B,) float64, same device.

    Only ``B * chunk * Q`` squared distances exist at any time.
    """
    a = _left(x)
    bt = _right_t(y)
    b, p, q = x.shape[0], x.shape[1], y.shape[1]
    row_sum = torch.zeros(b, dtype=torch.float64, device=x.device)
    col_min = None
    tile = torch.empty((b, min(chunk, p), q), dtype=x.dtype, device=x.device)
    for s in range(0, p, chunk):
        e = min(s + chunk, p)
        # one output buffer reused across the chunks of this batch
        d = torch.bmm(a[:, s:e], bt, out=tile) if e - s == tile.shape[1] else torch.bmm(a[:, s:e], bt)
        row_sum += d.amin(dim=2).clamp_(min=0).sum(dim=1, dtype=torch.float64)
        c = d.amin(dim=1)
        col_min = c if col_min is None else torch.minimum(col_min, c, out=col_min)
    assert col_min is not None
    return row_sum / p + col_min.clamp_(min=0).to(torch.float64).mean(dim=1)


def _pairs(n: int, m: int, symmetric: bool, batch: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Row-major (i, j) index batches: all n*m pairs, or i < j when ``symmetric``."""
    if not symmetric:
        total = n * m
        for s in range(0, total, batch):
            f = np.arange(s, min(s + batch, total), dtype=np.int64)
            yield f // m, f % m
        return
    counts = np.arange(n - 1, -1, -1, dtype=np.int64)  # row i has n-1-i pairs
    ends = np.cumsum(counts)
    starts = ends - counts
    total = int(ends[-1]) if n else 0
    for s in range(0, total, batch):
        f = np.arange(s, min(s + batch, total), dtype=np.int64)
        i = np.searchsorted(ends, f, side="right")
        yield i, i + 1 + (f - starts[i])


def _defaults(
    device: torch.device, batch_size: int | None, max_block_bytes: int | None, pair_bytes: int
) -> tuple[int, int]:
    """(pairs per step, tile bytes). ``pair_bytes``: one full P x Q distance matrix."""
    if device.type == "cuda":
        block = max_block_bytes or 256 * 2**20
        return batch_size or max(64, min(4096, block // pair_bytes)), block
    # measured on 2 cores: one thread and a 1 MiB tile (fits L2) is fastest for 2048
    # points; with more threads a few pairs per step keep every thread busy. Small
    # clouds are packed many pairs per tile so per-step overhead stays small.
    threads = max(1, torch.get_num_threads())
    block = max_block_bytes or (2**20 if threads == 1 else 2 * threads * 2**20)
    floor = 1 if threads == 1 else 2 * threads
    return batch_size or max(floor, min(4096, block // pair_bytes)), block



# --------------------------------------------------------------------------- #
# exact nearest-neighbour engine (CPU, numba)
# --------------------------------------------------------------------------- #
KD_VERSION = 1  # bump when the engine's results could change: resumable parts are then recomputed


@dataclass(frozen=True)
class CloudIndex:
    """k-d leaves of ``N`` clouds, built once and reused by every pair (see
    :mod:`spodify.metrics.nn_kernels`).

    Attributes:
        pts: ``(N, 3, L S)`` points in leaf order, ``S`` slots per leaf (a leaf with fewer
            points repeats its first one); float32 for float32 input, else float64.
        nodes: ``(N, 6, 2L)`` node boxes in the points' dtype, heap order (root 1,
            leaves L..2L-1).
        starts: ``(L + 1,)`` int64 leaf boundaries, the same for every cloud.
    """

    pts: np.ndarray
    nodes: np.ndarray
    starts: np.ndarray

    def __len__(self) -> int:
        return int(self.pts.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.starts[-1])

    def __getitem__(self, sel: slice | np.ndarray) -> CloudIndex:
        """A subset of the clouds (slice or index array), sharing no state."""
        if isinstance(sel, (int, np.integer)):
            raise TypeError("index a CloudIndex with a slice or an index array")
        return CloudIndex(self.pts[sel], self.nodes[sel], self.starts)

    def digest(self) -> str:
        """Content hash of the clouds (points and layout)."""
        h = hashlib.sha256(repr((self.pts.shape, str(self.pts.dtype), self.starts.tolist())).encode())
        h.update(np.ascontiguousarray(self.pts).data)
        return h.hexdigest()


def default_threads() -> int:
    """The CPUs this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def cloud_index(X: ArrayLike | CloudIndex, threads: int | None = None) -> CloudIndex:
    """Build the k-d leaves of every cloud of ``X (N, P, 3)`` (an index passes through).

    float32 clouds stay float32 (distances in float32, sums in float64; see the module
    docstring for the error bound); any other dtype becomes float64. ``threads``: worker
    threads over chunks of clouds (default: the CPUs of this process; the build kernel
    releases the GIL); the result does not depend on it.
    """
    from . import nn_kernels

    if isinstance(X, CloudIndex):
        return X
    x = _as_clouds(X, "X").cpu().numpy()
    x = np.ascontiguousarray(x if x.dtype in (np.float32, np.float64) else x.astype(np.float64))
    starts = nn_kernels.leaf_starts(x.shape[1], nn_kernels.S)
    pts = np.empty((x.shape[0], 3, nn_kernels.S * (len(starts) - 1)), dtype=x.dtype)
    nodes = np.empty((x.shape[0], 6, 2 * (len(starts) - 1)), dtype=x.dtype)
    chunks = [slice(s, s + 64) for s in range(0, x.shape[0], 64)]
    workers = max(1, min(int(threads or default_threads()), len(chunks)))
    if workers == 1:
        nn_kernels.build_index(x, starts, pts, nodes)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(lambda c: nn_kernels.build_index(x[c], starts, pts[c], nodes[c]), chunks))
    return CloudIndex(pts, nodes, starts)


def _tile_size(n: int, m: int, symmetric: bool) -> int:
    """Side of the square tiles of an ``n x m`` matrix: 32 clouds, smaller for small
    matrices so that there are about 16 tiles (never below 8): dynamic scheduling then
    balances two or more threads, where e.g. a 40 x 40 matrix in 32-tiles is one tile
    of 1024 pairs and three small ones. A function of the shape only, so a resumed run
    finds its tiles whatever its thread count."""
    pairs = n * (n - 1) // 2 if symmetric else n * m
    return int(min(32, max(8, math.ceil(math.sqrt(pairs / 16)))))


def _tiles(n: int, m: int, symmetric: bool, tile: int) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
    """Square tiles ``(r0, c0, ii, jj)`` of the matrix: all pairs, or i < j when symmetric."""
    out = []
    for r0 in range(0, n, tile):
        for c0 in range(r0 if symmetric else 0, m, tile):
            i, j = np.meshgrid(np.arange(r0, min(r0 + tile, n)), np.arange(c0, min(c0 + tile, m)), indexing="ij")
            keep = (i < j) if symmetric else np.ones(i.shape, dtype=bool)
            if keep.any():
                out.append((r0, c0, i[keep].astype(np.int64), j[keep].astype(np.int64)))
    return out


def _kd_matrix(
    ix: CloudIndex,
    iy: CloudIndex | None,
    *,
    threads: int | None,
    progress: bool,
    desc: str,
    resume_dir: str | os.PathLike[str] | None,
    tile: int | None = None,
) -> np.ndarray:
    """(N, M) float64 Chamfer matrix by the exact engine; see :func:`pairwise_chamfer`.
    ``tile``: tile side (default :func:`_tile_size`)."""
    from . import nn_kernels

    symmetric = iy is None
    iy = ix if iy is None else iy
    n, m = len(ix), len(iy)
    tile = tile or _tile_size(n, m, symmetric)
    final = parts = None
    if resume_dir is not None:
        key = hashlib.sha256(f"kd{KD_VERSION}:{symmetric}:{tile}:{ix.digest()}:{'' if symmetric else iy.digest()}".encode())
        digest = key.hexdigest()[:24]
        final = Path(resume_dir) / f"{digest}.npy"
        parts = Path(resume_dir) / f"{digest}.parts"
        if final.exists():
            D = np.load(final)
            if D.shape == (n, m):
                return D
    out = np.zeros((n, m), dtype=np.float64)
    todo = []
    total = n * (n - 1) // 2 if symmetric else n * m
    with tqdm(total=total, desc=desc, unit="pair", disable=not progress, smoothing=0.05) as bar:
        for r0, c0, ii, jj in _tiles(n, m, symmetric, tile):
            path = parts / f"{r0:07d}-{c0:07d}.npy" if parts is not None else None
            if path is not None and path.exists():
                vals = np.load(path)
                if vals.shape == ii.shape:
                    out[ii, jj] = vals
                    bar.update(len(ii))
                    continue
            todo.append((path, ii, jj))

        def run(item: tuple) -> tuple:
            path, ii, jj = item
            vals = np.empty(len(ii), dtype=np.float64)
            nn_kernels.chamfer_pairs(ix.pts, ix.nodes, ix.starts, iy.pts, iy.nodes, iy.starts, ii, jj, vals)
            if path is not None:
                atomic_save_npy(path, vals)
            return item, vals

        workers = max(1, min(int(threads or default_threads()), len(todo) or 1))
        if workers == 1:
            for item in todo:
                (_, ii, jj), vals = run(item)
                out[ii, jj] = vals
                bar.update(len(ii))
        else:
            # dynamic scheduling: a thread takes the next tile when it finishes one, so a
            # thread that the OS deschedules delays only its own tile (the kernel
            # releases the GIL); at most 2 tiles per thread are queued at a time
            with ThreadPoolExecutor(max_workers=workers) as pool:
                pending: set = set()
                it = iter(todo)
                for item in it:
                    pending.add(pool.submit(run, item))
                    if len(pending) >= 2 * workers:
                        break
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        (_, ii, jj), vals = f.result()
                        out[ii, jj] = vals
                        bar.update(len(ii))
                        nxt = next(it, None)
                        if nxt is not None:
                            pending.add(pool.submit(run, nxt))
    if symmetric:
        out = out + out.T  # diagonal stays exactly 0
    if final is not None and parts is not None:
        atomic_save_npy(final, out)
        shutil.rmtree(parts, ignore_errors=True)
    return out


# --------------------------------------------------------------------------- #
# grid lower bound and the bounded nearest-neighbour search
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class CloudGrid:
    """The data of :func:`chamfer_lower_bound` for ``N`` clouds on a ``G^3`` grid of the
    unit cube ``[-0.5, 0.5]^3`` (cells of side ``1 / G``; the border cells extend to
    infinity outwards, so every point of any cloud lies in exactly one cell's box).

    Attributes:
        cells: ``(N, C)`` int32, the occupied cells of each cloud (id ``(i G + j) G + k``
            for the cell ``[-0.5 + i / G, -0.5 + (i + 1) / G) x ...``), ascending; only
            the first ``ncell[n]`` of row n are used.
        counts: ``(N, C)`` float64, the cloud's points in each of those cells.
        ncell: ``(N,)`` int64.
        ell: ``(N, G^3)`` float32, for every cell c a lower bound of
            ``min_{x in box(c)} min_{b in cloud} |x - b|^2`` (squared length units; 0 for
            an occupied cell), below the exact value despite rounding (see
            :func:`spodify.metrics.nn_kernels.grid_sketch`).
        pcell: ``(N, L S)`` int32, the cell of every point of the cloud's index (slot
            order of :class:`CloudIndex`), for the bound of a pair's remaining points.
        n_points: points per cloud ``P``.
    """

    cells: np.ndarray
    counts: np.ndarray
    ncell: np.ndarray
    ell: np.ndarray
    pcell: np.ndarray
    n_points: int

    def __len__(self) -> int:
        return int(self.ell.shape[0])

    @property
    def G(self) -> int:
        return int(round(self.ell.shape[1] ** (1 / 3)))

    def __getitem__(self, sel: slice | np.ndarray) -> CloudGrid:
        if isinstance(sel, (int, np.integer)):
            raise TypeError("index a CloudGrid with a slice or an index array")
        return CloudGrid(self.cells[sel], self.counts[sel], self.ncell[sel], self.ell[sel], self.pcell[sel], self.n_points)


_GRID_CACHE: OrderedDict[tuple[str, int], CloudGrid] = OrderedDict()  # content digest -> grid, a few sets
_GRID_CACHE_SIZE = 6  # samples, references, training set of evaluate.py, with room for baselines


def cloud_grid(X: ArrayLike | CloudIndex, G: int | None = None, threads: int | None = None,
               cache: bool = True) -> CloudGrid:
    """The grid bound's data of every cloud of ``X`` (clouds or their :func:`cloud_index`).

    ``G``: cells per axis, a power of two (default ``nn_kernels.GRID`` = 16: 4096 cells,
    16 KiB of ``ell`` per cloud). Cost per cloud: a nearest-neighbour search down the
    cloud's tree from every empty cell. ``cache``: keep the last few results in memory
    keyed by the clouds' content (novelty searches the same training set once per
    generator). ``threads``: worker threads over chunks of clouds; the result does not
    depend on it.
    """
    from . import nn_kernels

    G = int(G or nn_kernels.GRID)
    if G < 1 or G & (G - 1) or G > 64:
        raise ValueError(f"G must be a power of two between 1 and 64, got {G}")
    ix = cloud_index(X, threads)
    key = (ix.digest(), G) if cache else None
    if key is not None and key in _GRID_CACHE:
        _GRID_CACHE.move_to_end(key)
        return _GRID_CACHE[key]
    n, p = len(ix), ix.n_points
    c = min(p, G**3)
    cells = np.zeros((n, c), dtype=np.int32)
    counts = np.zeros((n, c), dtype=np.float64)
    ncell = np.zeros(n, dtype=np.int64)
    ell = np.empty((n, G**3), dtype=np.float32)
    pcell = np.empty(ix.pts.shape[::2], dtype=np.int32)
    chunks = [slice(s, s + 64) for s in range(0, n, 64)]
    run = lambda sl: nn_kernels.grid_sketch(ix.pts[sl], ix.nodes[sl], ix.starts, G, cells[sl], counts[sl],  # noqa: E731
                                            ncell[sl], ell[sl], pcell[sl])
    workers = max(1, min(int(threads or default_threads()), len(chunks)))
    if workers == 1:
        for sl in chunks:
            run(sl)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(run, chunks))
    grid = CloudGrid(cells, counts, ncell, ell, pcell, p)
    if key is not None:
        _GRID_CACHE[key] = grid
        while len(_GRID_CACHE) > _GRID_CACHE_SIZE:
            _GRID_CACHE.popitem(last=False)
    return grid


def chamfer_lower_bound(X: ArrayLike | CloudIndex | CloudGrid, Y: ArrayLike | CloudIndex | CloudGrid,
                        G: int | None = None) -> np.ndarray:
    """``(N, M)`` float64 lower bounds of ``CD(X_i, Y_j)`` (squared length units)::

        LB(A, B) = sum_c h_A(c) ell_B(c) + sum_c h_B(c) ell_A(c)

    with ``h_A(c)`` the share of A's points in cell c and ``ell`` of :class:`CloudGrid`.
    Valid for any clouds, inside the unit cube or not: every point a of A lies in the
    (extended) box of its cell c, so ``min_b |a - b|^2 >= ell_B(c)``, and the mean over A
    is at least ``sum_c h_A(c) ell_B(c)``; likewise the other direction. The float64
    dot products of non-negative terms are within ``P 2^-53`` relative of their exact
    value (see :func:`nearest_chamfer` for the margin). Cost: one gather-multiply per
    occupied cell of either cloud (a few hundred for a 2048-point surface at G = 16).
    """
    from . import nn_kernels

    gx = X if isinstance(X, CloudGrid) else cloud_grid(X, G)
    gy = Y if isinstance(Y, CloudGrid) else cloud_grid(Y, G)
    if gx.ell.shape[1] != gy.ell.shape[1]:
        raise ValueError("the two grids have different resolutions")
    out = np.empty((len(gx), len(gy)))
    nn_kernels.grid_bounds(gx.cells, gx.counts, gx.ncell, gx.ell, float(gx.n_points), gy.cells, gy.counts, gy.ncell,
                           gy.ell, float(gy.n_points), np.arange(len(gx), dtype=np.int64), out)
    return out


@dataclass
class NearestStats:
    """Work of one :func:`nearest_chamfer` call.

    Attributes:
        queries: clouds of X; candidates: pairs searched over (``N x M``, less ``N``
            with ``exclude_self``); computed: pairs run through the exact kernel (in full
            or stopped early above the best so far); pruned: pairs never touched (their
            lower bound exceeded the best); distances: point-point distances computed;
            resumed: queries read back from ``resume_dir``, whose counts are those of the
            run that computed them; seconds: wall time of the call.
    """

    queries: int = 0
    candidates: int = 0
    computed: int = 0
    pruned: int = 0
    distances: int = 0
    resumed: int = 0
    seconds: float = 0.0

    @property
    def pruned_share(self) -> float:
        return self.pruned / self.candidates if self.candidates else 0.0

    def __add__(self, other: NearestStats) -> NearestStats:
        return NearestStats(*(getattr(self, f) + getattr(other, f) for f in
                              ("queries", "candidates", "computed", "pruned", "distances", "resumed", "seconds")))

    def as_dict(self) -> dict[str, float]:
        return {"queries": self.queries, "candidates": self.candidates, "computed": self.computed,
                "pruned": self.pruned, "distances": self.distances, "resumed": self.resumed, "seconds": self.seconds}


KEEP = 1.0 - 1e-6  # a candidate is pruned only if bound * KEEP > best: see nearest_chamfer
_NO_GRID = (np.zeros((1, 1), np.int32), np.zeros((1, 1), np.float32)) * 2  # placeholders when bound=False


def _to_f64(i: CloudIndex) -> CloudIndex:
    return i if i.pts.dtype == np.float64 else CloudIndex(i.pts.astype(np.float64), i.nodes.astype(np.float64), i.starts)


def nearest_chamfer(
    X: ArrayLike | CloudIndex,
    Y: ArrayLike | CloudIndex,
    *,
    exclude_self: bool = False,
    threads: int | None = None,
    progress: bool = True,
    desc: str = "nearest",
    resume_dir: str | os.PathLike[str] | None = None,
    bound: bool = True,
    grid: int | None = None,
    return_stats: bool = False,
) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, NearestStats]:
    """For every cloud of ``X``: its nearest cloud of ``Y`` by Chamfer distance, exactly,
    without the full matrix.

    The same values as ``D = pairwise_chamfer(X, Y, engine="kdtree")``, ``D.min(1)`` and
    ``D.argmin(1)`` (lowest index on ties), bit for bit; with ``exclude_self`` (``X`` and
    ``Y`` the same set, ``N == M``) the diagonal is left out (leave-one-out, as
    ``D + diag(inf)``); a query without any candidate gets ``(inf, -1)``.

    Search (``bound=True``): for a query A the lower bound :func:`chamfer_lower_bound`
    (grid of ``grid`` cells per axis, default 16) is computed for every candidate, the
    candidates are tried in ascending bound (stable: lower index first), each with the
    best CD so far as a limit (the kernel stops a pair once its partial sum exceeds it; a
    pair equal to the best is computed in full), and the search **stops at the first
    candidate with** ``bound * (1 - 1e-6) > best``: every later one has a bound at least
    as large and is pruned too. A computed pair also stops once its partial sums plus
    the grid bound of its points still to do (and of the other direction, while the first
    runs) exceed the best, with the same margin (:func:`nn_kernels._make_direction`).
    ``bound=False``: the previous search, every candidate
    computed (with the limit) in the order of a cheap proxy (:func:`nn_kernels.coarse_chamfer`).

    Why no pruned candidate B can be the nearest, or tie it: let ``cd`` be the exact CD
    of (A, B), ``cd~`` the engine's value, ``lb`` the exact bound and ``lb~`` the computed
    one. (1) ``lb <= cd`` (:func:`chamfer_lower_bound`; ``ell`` is stored below the exact
    cell distance). (2) ``lb~ <= lb (1 + 1e-12)``: sums of at most 2 P non-negative float64
    terms, relative error below ``2 P 2^-53``. (3) ``cd~ >= cd (1 - 3.1e-7)``: every
    float32 squared distance is within ``5 u = 3e-7`` of the exact one (module
    docstring), so is each per-point minimum; the float64 means add a few ``2^-53``
    (float64 clouds: ``5 2^-53``). Hence ``cd~ >= lb~ (1 - 3.1e-7) / (1 + 1e-12) >
    lb~ (1 - 1e-6) > best``: a pruned candidate's computed CD is *strictly* above the
    best computed CD, so it is neither the minimum nor a tie (ties, among computed
    candidates, go to the lowest index). Rows are spread over ``threads`` worker threads
    in chunks of 8; with ``resume_dir`` finished chunks are kept (keyed by the clouds'
    content and ``exclude_self``) and an interrupted call resumes.

    Args:
        X: ``(N, P, 3)`` clouds or their index; Y: ``(M, Q, 3)`` or index.
        exclude_self: leave-one-out within one set (needs ``N == M``).
        threads, progress (a bar counting queries), desc, resume_dir: as in
            :func:`pairwise_chamfer`.
        bound, grid: see above; the results do not depend on them.
        return_stats: also return a :class:`NearestStats` (pairs computed / pruned).

    Returns:
        ``(distances (N,) float64, indices (N,) int64)`` [, ``NearestStats``].
    """


    from . import nn_kernels

    t0 = time.perf_counter()
    ix, iy = cloud_index(X, threads), cloud_index(Y, threads)
    if ix.pts.dtype != iy.pts.dtype:
        ix, iy = _to_f64(ix), _to_f64(iy)
    n, m = len(ix), len(iy)
    if exclude_self and n != m:
        raise ValueError(f"exclude_self needs one set (N == M), got {n} and {m}")
    dist = np.zeros(n, dtype=np.float64)
    idx = np.zeros(n, dtype=np.int64)
    work = np.zeros((n, 3), dtype=np.int64)  # computed, pruned, distances per query
    stats = NearestStats(queries=n, candidates=n * m - (n if exclude_self else 0))
    parts = None
    if resume_dir is not None:
        key = hashlib.sha256(f"nn{KD_VERSION}b:{bool(exclude_self)}:{ix.digest()}:{iy.digest()}".encode()).hexdigest()[:24]
        parts = Path(resume_dir) / f"{key}.nearest"
        final = parts / "all.npy"
        if final.exists():
            got = np.load(final)
            if got.shape == (5, n):
                stats.computed, stats.pruned, stats.distances = (int(v) for v in got[2:].sum(axis=1))
                stats.resumed, stats.seconds = n, time.perf_counter() - t0
                out = (got[0].copy(), got[1].astype(np.int64))
                return (*out, stats) if return_stats else out
    chunk = 8
    todo = []
    with tqdm(total=n, desc=desc, unit="cloud", disable=not progress, smoothing=0.05) as bar:
        for r0 in range(0, n, chunk):
            path = parts / f"{r0:07d}.npy" if parts is not None else None
            if path is not None and path.exists():
                got = np.load(path)
                if got.shape == (5, min(chunk, n - r0)):
                    dist[r0 : r0 + chunk], idx[r0 : r0 + chunk] = got[0], got[1].astype(np.int64)
                    work[r0 : r0 + chunk] = got[2:].T.astype(np.int64)
                    stats.resumed += got.shape[1]
                    bar.update(got.shape[1])
                    continue
            todo.append((r0, path))
        if todo and bound:
            gx = cloud_grid(ix, grid, threads)
            gy = gx if iy is ix else cloud_grid(iy, grid, threads)
        level = min(32, len(ix.starts) - 1, len(iy.starts) - 1)

        def run(item: tuple) -> tuple:
            r0, path = item
            rows = np.arange(r0, min(r0 + chunk, n), dtype=np.int64)
            lb = np.zeros((len(rows), m))
            if bound:
                nn_kernels.grid_bounds(gx.cells, gx.counts, gx.ncell, gx.ell, float(gx.n_points), gy.cells, gy.counts,
                                       gy.ncell, gy.ell, float(gy.n_points), rows, lb)
                order = np.argsort(lb, axis=1, kind="stable").astype(np.int64)
            else:
                proxy = np.empty((len(rows), m))
                nn_kernels.coarse_chamfer(ix.nodes[rows], iy.nodes, level, proxy)
                order = np.argsort(proxy, axis=1, kind="stable").astype(np.int64)
            skip = rows.copy() if exclude_self else np.full(len(rows), -1, dtype=np.int64)
            d, i = np.empty(len(rows)), np.empty(len(rows), dtype=np.int64)
            st = np.zeros((len(rows), 3), dtype=np.int64)
            ref = (gx.pcell, gx.ell, gy.pcell, gy.ell) if bound else _NO_GRID
            nn_kernels.nearest_bounded(ix.pts, ix.nodes, ix.starts, iy.pts, iy.nodes, iy.starts, rows, order, lb, skip,
                                       KEEP, d, i, st, bound, *ref)
            d[i < 0] = np.inf  # no candidate (a one-cloud set without itself)
            if path is not None:
                atomic_save_npy(path, np.concatenate([np.stack([d, i.astype(np.float64)]), st.T.astype(np.float64)]))
            return r0, d, i, st

        workers = max(1, min(int(threads or default_threads()), len(todo) or 1))
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for r0, d, i, st in pool.map(run, todo):
                dist[r0 : r0 + len(d)], idx[r0 : r0 + len(d)] = d, i
                work[r0 : r0 + len(d)] = st
                bar.update(len(d))
    if parts is not None:
        atomic_save_npy(parts / "all.npy", np.concatenate([np.stack([dist, idx.astype(np.float64)]),
                                                           work.T.astype(np.float64)]))
    stats.computed, stats.pruned, stats.distances = (int(v) for v in work.sum(axis=0))
    stats.seconds = time.perf_counter() - t0
    logging.getLogger(__name__).info("%s: %d queries x %d: %d pairs computed, %d pruned (%.1f %%), %.1f s", desc, n, m,
                                     stats.computed, stats.pruned, 100 * stats.pruned_share, stats.seconds)
    return (dist, idx, stats) if return_stats else (dist, idx)


def pairwise_chamfer(
    X: ArrayLike | CloudIndex,
    Y: ArrayLike | CloudIndex | None = None,
    *,
    engine: Literal["auto", "kdtree", "torch"] = "auto",
    threads: int | None = None,
    resume_dir: str | os.PathLike[str] | None = None,
    batch_size: int | None = None,
    device: str | torch.device | None = None,
    progress: bool = True,
    dtype: torch.dtype = torch.float32,
    max_block_bytes: int | None = None,
    desc: str = "chamfer",
) -> np.ndarray:
    """Chamfer distance (PointFlow's, squared distances summed) between all pairs.

    Args:
        X: ``(N, P, 3)`` clouds (numpy or torch), or their :func:`cloud_index`.
        Y: ``(M, Q, 3)`` clouds or index; ``None`` means ``Y = X``, computed from the
            upper triangle only (half the work), mirrored, with an exact zero diagonal.
        engine: ``"kdtree"``: the exact nearest-neighbour engine on CPU (numba; float32
            distances for float32 clouds, float64 otherwise; see the module docstring);
            ``"torch"``: brute force in blocks on ``device`` (``dtype``); ``"auto"``: ``"torch"`` when ``device`` resolves to
            CUDA and X is not an index, else ``"kdtree"``.
        threads: kdtree: worker threads (default: the CPUs of this process's affinity).
            torch: unused (torch's own thread setting applies).
        resume_dir: kdtree only: every finished tile is saved below this folder and an
            interrupted call with the same clouds resumes from them; the finished matrix
            is kept there as ``<digest>.npy`` (digest of the clouds' bytes) and returned
            by later calls without any computation. Ignored by the torch engine.
        batch_size: torch: pairs per step (default: as many full ``P x Q`` matrices as
            fit the tile, at least 1 with one torch thread, else twice the thread count;
            at least 64 on CUDA; at most 4096).
        device: torch: ``"cpu"``, ``"cuda"``, ...; ``None`` picks CUDA when available.
        progress: show a tqdm bar counting pairs.
        dtype: compute dtype, float32 (default) or float64; the kdtree engine computes
            float64 clouds in float64 whatever ``dtype`` says.
        max_block_bytes: torch: bound on the squared-distance tile
            ``B * Pc * Q * itemsize`` (default on CPU: 1 MiB with one thread, 2 MiB per
            thread otherwise; 256 MiB on CUDA). ``Pc`` (points of X per chunk) is
            derived from it.
        desc: progress-bar label.

    Returns:
        ``(N, M)`` float64 numpy array, squared length units.
    """
    if engine not in ("auto", "kdtree", "torch"):
        raise ValueError(f"unknown Chamfer engine {engine!r}; choose auto, kdtree or torch")
    indexed = isinstance(X, CloudIndex) or isinstance(Y, CloudIndex)
    if engine == "auto":
        engine = "kdtree" if indexed or resolve_device(device).type != "cuda" else "torch"
    if engine == "kdtree":
        ix = cloud_index(X, threads)
        iy = None if Y is None else cloud_index(Y, threads)
        if dtype == torch.float64 or (iy is not None and ix.pts.dtype != iy.pts.dtype):
            # float64 asked for, or mixed dtypes: one kernel, in float64
            ix, iy = (None if i is None else CloudIndex(i.pts.astype(np.float64), i.nodes.astype(np.float64), i.starts)
                      for i in (ix, iy))
        return _kd_matrix(ix, iy, threads=threads, progress=progress, desc=desc, resume_dir=resume_dir)
    if indexed:
        raise ValueError("the torch engine needs point clouds, not a CloudIndex")
    x = _as_clouds(X, "X")
    symmetric = Y is None
    y = x if symmetric else _as_clouds(Y, "Y")
    dev = resolve_device(device)
    itemsize = torch.empty((), dtype=dtype).element_size()
    batch, block = _defaults(dev, batch_size, max_block_bytes, x.shape[1] * y.shape[1] * itemsize)
    if batch < 1 or block < 1:
        raise ValueError("batch_size and max_block_bytes must be positive")
    x = x.to(device=dev, dtype=dtype)
    y = x if symmetric else y.to(device=dev, dtype=dtype)
    n, m, q = x.shape[0], y.shape[0], y.shape[1]
    chunk = max(1, min(x.shape[1], block // (batch * q * itemsize)))
    out = torch.zeros((n, m), dtype=torch.float64)
    total = n * (n - 1) // 2 if symmetric else n * m
    with torch.inference_mode(), tqdm(total=total, desc=desc, unit="pair", disable=not progress, smoothing=0.05) as bar:
        for ii, jj in _pairs(n, m, symmetric, batch):
            ti, tj = torch.from_numpy(ii), torch.from_numpy(jj)
            xs = x.index_select(0, ti.to(dev))
            ys = y.index_select(0, tj.to(dev))
            out[ti, tj] = _chamfer_batch(xs, ys, chunk).cpu()
            bar.update(len(ii))
    res = out.numpy()
    if symmetric:
        res = res + res.T  # diagonal stays exactly 0
    return res


def chamfer_distance(a: ArrayLike, b: ArrayLike, dtype: torch.dtype = torch.float64) -> float:
    """CD between two clouds ``a (P, 3)`` and ``b (Q, 3)``: the kdtree engine on one pair, float64 by default.

    Exact nearest neighbours, so any P and Q (100 000 surface samples per mesh in
    ``generate.py mode=reconstruct``) cost about a second, not P x Q distances.

    Returns:
        The Chamfer distance in squared length units.
    """
    x = _as_clouds(torch.as_tensor(np.asarray(a))[None], "a")
    y = _as_clouds(torch.as_tensor(np.asarray(b))[None], "b")
    return float(pairwise_chamfer(x, y, engine="kdtree", threads=1, progress=False, dtype=dtype)[0, 0])


def _emd_pair(a: np.ndarray, b: np.ndarray, method: str) -> float:
    if method == "exact":
        from scipy.optimize import linear_sum_assignment
        from scipy.spatial.distance import cdist

        if len(a) != len(b):
            raise ValueError("exact EMD needs clouds with equal point counts")
        cost = cdist(a, b)
        r, c = linear_sum_assignment(cost)
        return float(cost[r, c].mean())
    import point_cloud_utils as pcu

    emd, _ = pcu.earth_movers_distance(a, b)
    return float(emd)


def _auction_matrix(x: np.ndarray, y: np.ndarray, symmetric: bool, eps: float, threads: int | None,
                    progress: bool, desc: str) -> np.ndarray:
    from . import emd_kernels

    if x.shape[1] != y.shape[1]:
        raise ValueError(f"auction EMD needs clouds with equal point counts, got {x.shape[1]} and {y.shape[1]}")
    n, m = len(x), len(y)
    out = np.zeros((n, m), dtype=np.float64)
    chunks = [(ii, jj) for ii, jj in _pairs(n, m, symmetric, batch=8)]

    def run(item: tuple) -> tuple:
        ii, jj = item
        vals, lower = np.empty(len(ii)), np.empty(len(ii))
        emd_kernels.emd_pairs(x, y, ii, jj, eps, 5.0, vals, lower)
        return ii, jj, vals

    total = n * (n - 1) // 2 if symmetric else n * m
    workers = max(1, min(int(threads or default_threads()), len(chunks) or 1))
    with tqdm(total=total, desc=desc, unit="pair", disable=not progress) as bar, \
            ThreadPoolExecutor(max_workers=workers) as pool:
        for ii, jj, vals in pool.map(run, chunks):
            out[ii, jj] = vals
            bar.update(len(ii))
    return out + out.T if symmetric else out


def pairwise_emd(
    X: ArrayLike,
    Y: ArrayLike | None = None,
    *,
    method: Literal["exact", "auction", "sinkhorn"] = "exact",
    eps: float = 1e-4,
    threads: int | None = None,
    progress: bool = True,
    desc: str = "emd",
) -> np.ndarray:
    """Earth mover's distance between all pairs: mean Euclidean (not squared) transport
    cost per point under uniform weights, PointFlow's ``emd_approx`` quantity
    (``match_cost / N``; its CUDA ``approxmatch`` is itself an approximation).

    Methods:
        ``"exact"``: optimal assignment (scipy ``linear_sum_assignment``; with equal
            point counts and uniform weights the optimal plan is a permutation).
        ``"auction"``: :mod:`spodify.metrics.emd_kernels` (numba, epsilon-scaling
            auction, equal point counts): a true assignment, so never below the exact
            value, and at most ``eps`` (length units) above it by eps-complementary
            slackness; tests/test_emd.py checks that bracket against scipy. Pairs are
            spread over ``threads`` worker threads.
        ``"sinkhorn"``: point-cloud-utils' ``earth_movers_distance`` (entropic
            Sinkhorn, 100 iterations): not converged at 2048 points, biased low, slow;
            kept for comparison only.

        Cost per pair of each, measured: docs/performance.md (Metrics).

    Args:
        X: ``(N, P, 3)``; Y: ``(M, P, 3)`` or ``None`` (``Y = X``, upper triangle only).
        method: see above.
        eps: auction only: the final epsilon, the bound on ``EMD_auction - EMD``.
        threads: auction only: worker threads (default: the CPUs of this process).
        progress: tqdm bar over pairs.

    Returns:
        ``(N, M)`` float64, length units.
    """
    if method not in ("exact", "auction", "sinkhorn"):
        raise ValueError(f"unknown EMD method {method!r}; choose exact, auction or sinkhorn")
    if not eps > 0:
        raise ValueError(f"eps must be positive, got {eps}")
    x = _as_clouds(X, "X").cpu().double().numpy()
    symmetric = Y is None
    y = x if symmetric else _as_clouds(Y, "Y").cpu().double().numpy()
    if method == "auction":
        return _auction_matrix(np.ascontiguousarray(x), np.ascontiguousarray(y), symmetric, float(eps), threads,
                               progress, desc)
    n, m = len(x), len(y)
    out = np.zeros((n, m), dtype=np.float64)
    total = n * (n - 1) // 2 if symmetric else n * m
    with tqdm(total=total, desc=desc, unit="pair", disable=not progress) as bar:
        for ii, jj in _pairs(n, m, symmetric, batch=64):
            for i, j in zip(ii, jj):
                out[i, j] = _emd_pair(x[i], y[j], method)
            bar.update(len(ii))
    return out + out.T if symmetric else out
