"""The encoder's Dask backend: encoding and the spectral basis on a `dask.distributed` cluster.

    encoder.backend=dask encoder.scheduler=tcp://host:8786   an existing cluster
    encoder.backend=dask                                     a LocalCluster of encoder.workers processes

Nothing here is new math or a new store. Encoding submits one task per missing store
row (with store_projected=alpha, one per chunk of rows outside the basis, running `_alpha_task`,
which stores their α), each running the local path's `_encode_task` (which writes its row into the
`CoefficientStore` atomically: the store is the only channel of results, so a task
that runs twice — a worker lost after writing — writes the same file again and a
killed writer never leaves a row that reads as valid). The spectral basis runs the
block functions of `spodify.encoder.basis` (`gram_block`, `factor_gram`,
`basis_block`) as tasks over column blocks of the store rows: the Gram matrix is a
tree sum of the blocks' X_b X_bᵀ, factored on the client, and every block task
writes its rows of V into one memory-mapped basis file.

Requirements on a real cluster: the workers import `spodify` (same version), and
`paths.cache_dir` (the store and the artifact) is on a filesystem every worker and
the client see at the same path.
"""

from __future__ import annotations

import logging
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, Optional, Sequence

import numpy as np
from tqdm.auto import tqdm

from spodify.config import cfg_value
from spodify.data.procedural import ProceduralError
from spodify.encoder.basis import (
    SpectralBasis,
    basis_block,
    basis_projector,
    column_blocks,
    factor_gram,
    finish_basis,
    gram_block,
    open_basis_memmap,
)
from spodify.encoder.store import CoefficientStore

log = logging.getLogger(__name__)

BACKENDS = ("local", "dask")


def _require_distributed():
    try:
        import distributed  # noqa: F401
    except ImportError as exc:  # pragma: no cover - the dev extra installs it
        raise ImportError(
            "encoder.backend=dask needs dask.distributed: pip install 'spodify[dask]' (or 'dask[distributed]')"
        ) from exc
    return distributed


@contextmanager
def dask_client(scheduler: Optional[str] = None, workers: int = 2) -> Iterator["distributed.Client"]:  # noqa: F821
    """A `distributed.Client`: connected to `scheduler` (an address such as tcp://host:8786,
    or a scheduler file path ending in .json), or to a new LocalCluster of `workers`
    single-threaded worker processes (OMP_NUM_THREADS=1) that is closed on exit."""
    distributed = _require_distributed()
    if scheduler:
        if str(scheduler).endswith(".json"):
            client = distributed.Client(scheduler_file=str(scheduler))
        else:
            client = distributed.Client(str(scheduler))
        try:
            yield client
        finally:
            client.close()
        return
    # An in-process scheduler logs every worker start at INFO into Hydra's console and train.log.
    logging.getLogger("distributed").setLevel(logging.WARNING)
    cluster = distributed.LocalCluster(
        n_workers=max(1, int(workers)),
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        env={"OMP_NUM_THREADS": "1"},
    )
    client = distributed.Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


class LazyClient:
    """The Dask client an encoder config asks for, started on first use (a run whose rows
    and artifact are all cached never starts a cluster). `get()` is None for backend=local."""

    def __init__(self, encoder_cfg) -> None:
        backend = cfg_value(encoder_cfg, "backend", "local")
        self.backend = str(getattr(backend, "value", backend))  # EncoderBackend or a plain string
        if self.backend not in BACKENDS:
            raise ValueError(f"encoder.backend={self.backend!r}: choose one of {', '.join(BACKENDS)}")
        self.scheduler, self.workers = cfg_value(encoder_cfg, "scheduler", None), cfg_value(encoder_cfg, "workers", 2)
        self._cm = None
        self._client = None

    def get(self):
        if self.backend == "local":
            return None
        if self._client is None:
            self._cm = dask_client(self.scheduler, self.workers)
            self._client = self._cm.__enter__()
            log.info("encoder on Dask: %s", self._client)
        return self._client

    def close(self) -> None:
        if self._cm is not None:
            self._cm.__exit__(None, None, None)
        self._cm = self._client = None


@contextmanager
def encoder_client(encoder_cfg) -> Iterator[LazyClient]:
    """A `LazyClient` for the config, closed (with its LocalCluster, if any) on exit."""
    lazy = LazyClient(encoder_cfg)
    try:
        yield lazy
    finally:
        lazy.close()


# --------------------------------------------------------------------------- encoding



def _not_shared(what: str, store) -> RuntimeError:
    """The error for a row a worker wrote that this machine cannot see (the store is not shared)."""
    return RuntimeError(
        f"a Dask worker {what}, but this machine does not see that file: the store ({store.root}) must be on a "
        "filesystem shared by the client and every worker (set paths.cache_dir to such a path)"
    )

def encode_on_dask(
    client,
    todo: Sequence[tuple[object, str]],
    store: CoefficientStore,
    task: Callable,
    handle: Callable[[tuple[str, str, Optional[str], float], object], None],
) -> None:
    """Run `task(source, store_root, settings)` for each (source, key) of `todo` on the cluster.

    `handle(result, source)` is called once per source as results arrive, in
    completion order; `result` = (id, key, failure reason or None, seconds). A task
    whose worker died more often than the scheduler allows (KilledWorker), or that
    raised inside Dask, is reported as a failure of that mesh but not recorded in
    the store: a re-run tries it again. The store is the record: a task reported lost
    whose row is nevertheless there (its worker died after the atomic write, before
    telling the scheduler) counts as encoded.
    """
    distributed = _require_distributed()
    root = str(Path(store.root).resolve())
    todo = list(todo)
    n = len(todo)
    submitted = client.map(task, [src for src, _ in todo], [root] * n, [store.settings] * n,
                           key=[f"spodify-encode-{key}-{src.id}" for src, key in todo], pure=False)
    futures = dict(zip(submitted, todo))
    del submitted
    for fut in distributed.as_completed(futures):
        src, key = futures.pop(fut)
        try:
            result = fut.result()
        except ProceduralError:  # our generator's bug, not a lost worker: stop the run
            raise
        except Exception as exc:  # noqa: BLE001 — a lost worker must not stop the other meshes
            if store.has(key):  # the row was written, then the worker died before reporting: the store decides
                result = (src.id, key, None, 0.0)
            else:
                result = (src.id, key, f"dask: {type(exc).__name__}: {exc}", 0.0)
        fut.release()
        if result[2] is None and not store.has(key):
            raise _not_shared(f"encoded {src.label} into {store.row_path(key)}", store)
        handle(result, src)


def encode_alpha_on_dask(
    client,
    chunks: Sequence[Sequence[tuple[object, str, str]]],
    store: CoefficientStore,
    task: Callable,
    args: tuple,
    handle: Callable[[tuple, object], None],
) -> None:
    """Run `task(chunk, *args)` (`spodify.pipeline.prepare._alpha_task`: encode, project, store α only) for each
    chunk of (source, row key, α key) on the cluster; `handle(result, source)` per item as chunks complete.

    As `encode_on_dask`: the store is the record. A chunk lost with its worker (or raising inside Dask) is
    reported item by item: an item whose α is in the store counts as done, the others as failures of that
    mesh that are not recorded in the store (a re-run tries them again)."""
    distributed = _require_distributed()
    chunks = [list(c) for c in chunks if len(c)]
    submitted = client.map(task, chunks, *[[a] * len(chunks) for a in args],
                           key=[f"spodify-alpha-{c[0][2]}-{len(c)}" for c in chunks], pure=False)
    futures = dict(zip(submitted, chunks))
    del submitted
    for fut in distributed.as_completed(futures):
        chunk = futures.pop(fut)
        try:
            results = fut.result()
        except ProceduralError:  # our generator's bug, not a lost worker: stop the run
            raise
        except Exception as exc:  # noqa: BLE001 — a lost worker must not stop the other meshes
            results = [(src.id, akey, None if store.has_alpha(akey) else f"dask: {type(exc).__name__}: {exc}", 0.0, "encoded")
                       for src, _, akey in chunk]
        fut.release()
        by_id = {src.id: (src, akey) for src, _, akey in chunk}
        for result in results:
            src, akey = by_id[result[0]]
            if result[2] is None and not store.has_alpha(akey):
                raise _not_shared(f"stored the α of {src.label} at {store.alpha_path(akey)}", store)
            handle(result, src)


# --------------------------------------------------------------------------- spectral basis


def _store_columns(store_root: str, settings: dict, keys: Sequence[str], a: int, b: int) -> np.ndarray:
    """X[:, a:b] read from the store's memory-mapped rows, float32 (n, b − a)."""
    return CoefficientStore(store_root, settings).matrix(list(keys)).columns(a, b)


def _gram_task(store_root: str, settings: dict, keys: Sequence[str], a: int, b: int) -> np.ndarray:
    return gram_block(_store_columns(store_root, settings, keys, a, b))


def _add(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return x + y


def _basis_task(store_root: str, settings: dict, keys: Sequence[str], a: int, b: int, proj: np.ndarray,
                basis_tmp: Optional[str]) -> Optional[np.ndarray]:
    """Rows a:b of V: written into the shared memory map `basis_tmp` (returns None), or returned."""
    block = basis_block(_store_columns(store_root, settings, keys, a, b), proj)
    if basis_tmp is None:
        return block
    V = np.load(basis_tmp, mmap_mode="r+")
    V[a:b] = block
    V.flush()
    del V
    return None


def fit_spectral_basis_dask(
    client,
    store: CoefficientStore,
    keys: Sequence[str],
    max_rank: Optional[int] = None,
    basis_out: str | Path | None = None,
    block_columns: int = 1 << 16,
    rtol: float = 1e-6,
    progress: bool = True,
) -> SpectralBasis:
    """`fit_spectral_basis` of X = store rows `keys` (n × m), with the column blocks as Dask tasks.

    Gram: one task per column block computes X_b X_bᵀ (float64, n × n), summed as a
    binary tree on the workers; the client factors G (n × n eigh, `factor_gram`). V:
    one task per column block writes V[a:b] = X_bᵀ U Σ⁻¹ into `basis_out` (a float32
    .npy memory map on the shared filesystem, renamed into place when all blocks are
    done) or, without `basis_out`, returns it to the client. Same α (n × r), σ (r,),
    V (m × r) as the local path up to the order of floating-point summation.
    Memory per task: n · block_columns · 12 bytes plus the n × n Gram (8 n² bytes).
    """
    distributed = _require_distributed()
    keys = list(keys)
    if not keys:
        raise ValueError("cannot fit a spectral basis to zero shapes")
    n = len(keys)
    m = int(store.load(keys[0]).shape[0])
    root = str(Path(store.root).resolve())
    blocks = list(column_blocks(m, block_columns))
    [keys_f] = client.scatter([keys], broadcast=True, hash=False)

    parts = [client.submit(_gram_task, root, store.settings, keys_f, a, b, pure=False) for a, b in blocks]
    done = distributed.as_completed(parts)
    level = parts
    while len(level) > 1:  # tree sum: partial Grams are freed as soon as they are added
        level = [client.submit(_add, level[i], level[i + 1], pure=False) if i + 1 < len(level) else level[i]
                 for i in range(0, len(level), 2)]
    total = level[0]
    del parts, level
    for _ in tqdm(done, total=len(blocks), desc="SVD (dask): Gram matrix", disable=not progress, unit="block"):
        pass
    gram = total.result()
    del total
    if gram.shape != (n, n):
        raise RuntimeError(f"Dask Gram matrix has shape {gram.shape}, expected {(n, n)}")
    sigma, U = factor_gram(gram, max_rank, rtol)
    rank = sigma.shape[0]
    [proj_f] = client.scatter([basis_projector(sigma, U)], broadcast=True, hash=False)

    tmp: Optional[str] = None
    if basis_out is not None:
        V_tmp = open_basis_memmap(basis_out, m, rank)
        tmp = str(Path(V_tmp.filename).resolve())
        V_tmp.flush()
        del V_tmp
    futs = {client.submit(_basis_task, root, store.settings, keys_f, a, b, proj_f, tmp, pure=False): (a, b) for a, b in blocks}
    V = np.empty((m, rank), dtype=np.float32) if tmp is None else None
    for fut in tqdm(distributed.as_completed(futs), total=len(blocks), desc="SVD (dask): basis", disable=not progress, unit="block"):
        a, b = futs.pop(fut)
        block = fut.result()
        if V is not None:
            V[a:b] = block
    if tmp is not None:
        V = finish_basis(tmp, basis_out)
    return SpectralBasis(features=U * sigma, singular_values=sigma, basis=V)


def _project_task(store_root: str, settings: dict, keys: Sequence[str], basis_path: str) -> np.ndarray:
    from spodify.encoder.basis import project

    rows = CoefficientStore(store_root, settings).matrix(list(keys)).rows(0, len(keys))
    return project(rows, np.load(basis_path, mmap_mode="r"))


def project_dask(client, store: CoefficientStore, keys: Sequence[str], basis_path: str | Path, block_rows: int = 256,
                 progress: bool = True) -> np.ndarray:
    """α = C V (k × r, float64) of store rows `keys`, one task per block of `block_rows` rows; V is
    read from `basis_path` (a .npy on the shared filesystem) by each task, memory-mapped."""
    distributed = _require_distributed()
    keys = list(keys)
    root, path = str(Path(store.root).resolve()), str(Path(basis_path).resolve())
    spans = list(column_blocks(len(keys), block_rows))
    futs = {client.submit(_project_task, root, store.settings, keys[a:b], path, pure=False): (a, b) for a, b in spans}
    parts: dict[int, np.ndarray] = {}
    for fut in tqdm(distributed.as_completed(futs), total=len(spans), desc="project (dask)", disable=not progress, unit="block"):
        parts[futs.pop(fut)[0]] = fut.result()
    return np.concatenate([parts[a] for a, _ in spans])


__all__ = ["BACKENDS", "project_dask", "LazyClient", "dask_client", "encoder_client", "encode_on_dask", "encode_alpha_on_dask",
           "fit_spectral_basis_dask"]
