"""The encoder over a data set: sources → coefficient store → (selection) → SVD → spectral artifact.

    sources ─► encode_mesh each (spodify.encoder.encode; parallel processes or Dask tasks) ─► store rows
    shapes ─► split_ids: training candidates, validation, test (one seeded permutation)
    training candidates ─► select_fit_ids: fit | projected
    store rows of the fit split ─► SVD ─► artifact (α = UΣ, σ, V); projected, validation, test ─► α = C V
    then diagnostics, pictures (spodify.viz) and report.json beside the artifact

With encoder.store_projected=alpha (the default) the order changes, so that only the fit rows are
ever stored in full (docs/encoder.md, "Storage"):

    sources ─► store keys (no encoding) ─► split_ids over every listed shape ─► select_fit_ids
    fit sources ─► encode_sources: full rows ─► SVD (or the finished basis of an interrupted build)
    every other source ─► encode_alpha: encode, project α = C V in the worker, store α only

Entry points:
  encode_sources(sources, store, ...)             many meshes → store rows (parallel, resumable;
                                                  processes here or tasks on Dask, see spodify.pipeline.dask_backend)
  encode_alpha(sources, store, basis_path, ...)   many meshes → their α on a basis, stored without their rows
                                                  (same parallelism and resumability)
  prepare_artifact(data_cfg, encoder_cfg, cache)  the whole thing, cached by content
  check_d_fits(d, data_cfg, encoder_cfg)          fail before encoding when d cannot fit the basis
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from datetime import datetime, timezone
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import trimesh
from filelock import FileLock
from tqdm.auto import tqdm

from spodify.config import STORE_PROJECTED, as_dict, cfg_value
from spodify.data.meshio import MeshError
from spodify.data.procedural import ProceduralError
from spodify.data.sources import ShapeSource, category_names, list_sources
from spodify.encoder.artifact import SPLITS, SpectralArtifact, artifact_is_complete, save_artifact
from spodify.encoder.basis import SpectralBasis, column_blocks, fit_spectral_basis, project
from spodify.encoder.encode import encode_mesh, store_for
from spodify.encoder.store import CoefficientStore, basis_digest
from spodify.encoder.wavelet import lowpass_shape
from spodify.io import atomic_save_npy, atomic_write_json, read_json
from spodify.validation import d_fit_problem, fit_count, training_candidates

log = logging.getLogger(__name__)


def _encode_task(source: ShapeSource, store_root: str, settings: dict) -> tuple[str, str, str | None, float]:
    """Worker: encode one source into the store. Returns (id, key, failure reason, seconds)."""
    store = CoefficientStore(store_root, settings)
    key = store.key(source.fingerprint())
    t0 = time.perf_counter()
    try:
        mesh = source.load()
        row, transform = encode_mesh(mesh, settings)
    except MeshError as exc:
        store.write_failure(key, {"id": source.id, "source": source.label, "reason": exc.reason})
        return source.id, key, exc.reason, time.perf_counter() - t0
    except ProceduralError:  # our generator's bug, not a bad mesh: stop the run, record nothing
        raise
    except Exception as exc:  # never let one mesh stop the run
        reason = f"{type(exc).__name__}: {exc}"
        store.write_failure(key, {"id": source.id, "source": source.label, "reason": reason})
        return source.id, key, reason, time.perf_counter() - t0
    seconds = time.perf_counter() - t0
    store.write(key, row, {"id": source.id, "source": source.label, "transform": transform.to_dict(), "seconds": seconds})
    return source.id, key, None, seconds


def _init_worker() -> None:
    """One thread per worker process. numpy's BLAS reads OMP_NUM_THREADS only when it loads, which a
    forked child has done already, so its pool is limited here (threadpoolctl): with two BLAS threads
    per worker the projection α = C V of a 256³ chunk ran 5–10× slower on two cores."""
    os.environ["OMP_NUM_THREADS"] = "1"
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


@dataclass
class EncodeReport:
    """Which sources made it into the store (id → key) and which failed (with reasons)."""

    keys: dict[str, str] = field(default_factory=dict)
    failures: list[dict] = field(default_factory=list)
    computed: int = 0
    reused: int = 0
    seconds: float = 0.0


def encode_sources(
    sources: Sequence[ShapeSource],
    store: CoefficientStore,
    workers: int = 2,
    progress: bool = True,
    retry_failures: bool = False,
    client=None,
) -> EncodeReport:
    """Encode every source whose row is missing; report failures and go on.

    Resumable: rows already in the store (same settings, same content) are reused.
    Known failures are reported again without recomputation unless retry_failures.
    With a `dask.distributed.Client` (or a `spodify.pipeline.dask_backend.LazyClient`, started
    only if some row is missing), each missing row is one task on its cluster (the
    store must then be on a filesystem the workers share); otherwise `workers` local
    processes (0: this process).
    """
    report = EncodeReport()
    if swept := store.sweep_temporaries():
        log.info("removed %d temporary file(s) of an interrupted encode under %s", swept, store.root)
    todo = _rows_to_compute(sources, store, report, retry_failures, progress)
    t0 = time.perf_counter()
    bar = tqdm(total=len(todo), desc=f"encode R={store.settings['resolution']}", disable=not progress, unit="mesh")

    def handle(result: tuple[str, str, str | None, float], src: ShapeSource) -> None:
        sid, key, reason, _ = result
        if reason is None:
            report.keys[sid] = key
            report.computed += 1
        else:
            report.failures.append({"id": sid, "source": src.label, "reason": reason})
            log.warning("skipped %s: %s", src.label, reason)
        bar.update(1)

    _run_encode_tasks(todo, store, workers, client, handle)
    bar.close()
    report.seconds = time.perf_counter() - t0
    order = {s.id: i for i, s in enumerate(sources)}
    report.keys = dict(sorted(report.keys.items(), key=lambda kv: order[kv[0]]))
    return report


def _rows_to_compute(sources: Sequence[ShapeSource], store: CoefficientStore, report: EncodeReport, retry_failures: bool,
                     progress: bool) -> list[tuple[ShapeSource, str]]:
    """(source, key) of every row to encode; rows in the store and known failures go to `report`."""
    todo: list[tuple[ShapeSource, str]] = []
    for src in tqdm(sources, desc="encode: index", disable=not progress or len(sources) < 2000, unit="shape"):
        key = store.key(src.fingerprint())
        problem = store.row_problem(key)
        if problem is None:
            report.keys[src.id] = key
            report.reused += 1
            continue
        if problem != "missing":  # truncated or damaged: encode it again
            log.warning("re-encoding %s: its stored row is bad (%s)", src.label, problem)
            todo.append((src, key))
        elif not retry_failures and src.path is not None and (rec := store.failure(key)) is not None:
            # files only: an embedded shape is cheap to retry, and a failure recorded by an
            # older spodify or manifold3d must not hide it forever
            report.failures.append(rec)
        else:
            todo.append((src, key))
    return todo


def _run_encode_tasks(todo: list[tuple[ShapeSource, str]], store: CoefficientStore, workers: int, client, handle) -> None:
    """`_encode_task` for every (source, key): on Dask, in local processes, or here; `handle` each result."""
    if client is not None and todo and hasattr(client, "get") and not hasattr(client, "submit"):
        client = client.get()  # a LazyClient: start the cluster now that there is work
    if client is not None and todo:
        from spodify.pipeline.dask_backend import encode_on_dask

        encode_on_dask(client, todo, store, _encode_task, handle)
    elif workers and workers > 0 and len(todo) > 1:
        context = get_context("fork" if platform.system() == "Linux" else "spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker) as pool:
            futures = {pool.submit(_encode_task, src, str(store.root), store.settings): src for src, _ in todo}
            for fut in as_completed(futures):
                handle(fut.result(), futures[fut])
    else:
        for src, _ in todo:
            handle(_encode_task(src, str(store.root), store.settings), src)


# --------------------------------------------------------------------------- α rows (store_projected=alpha)

ALPHA_CHUNK_BYTES = 256 << 20  # the rows one α task holds before projecting them as one block (each pass over V is shared)
ALPHA_CHUNK_ROWS = 64


def store_mode(encoder_cfg) -> str:
    """encoder.store_projected: "alpha" or "full". A config without the key (written before it existed,
    e.g. the config of an older run whose artifact is rebuilt) means "full", what it was built with."""
    mode = cfg_value(encoder_cfg, "store_projected", "full")
    mode = str(getattr(mode, "value", mode))
    if mode not in STORE_PROJECTED:
        raise ValueError(f"encoder.store_projected={mode!r}: choose one of {', '.join(STORE_PROJECTED)}")
    return mode


@dataclass
class AlphaReport:
    """Which sources have an α on the basis (id → α key) and which failed, and how each α came about."""

    keys: dict[str, str] = field(default_factory=dict)
    failures: list[dict] = field(default_factory=list)
    reused: int = 0  # an α on this basis was in the store
    from_rows: int = 0  # projected from the shape's full row in the store: nothing encoded
    encoded: int = 0  # encoded and projected: the store had nothing of it for any basis
    reencoded: int = 0  # encoded again because the basis changed: the store had its α on another basis only
    other_bases: list[str] = field(default_factory=list)  # the basis ids those older α were for
    seconds: float = 0.0

    def summary(self) -> dict:
        return {"reused": self.reused, "projected_from_full_rows": self.from_rows, "encoded": self.encoded,
                "reencoded_basis_changed": self.reencoded, "other_bases": self.other_bases, "failed": len(self.failures),
                "seconds": self.seconds}


def _alpha_task(items: list[tuple[ShapeSource, str, str]], store_root: str, settings: dict, basis_path: str,
                basis_sha: str) -> list[tuple[str, str, str | None, float, str]]:
    """Worker: α = C V of a chunk of (source, row key, α key), stored as α only. Each row is the stored full
    row when there is one, else encoded here; the chunk's rows are projected as one block (one pass over V).
    Returns (id, α key, failure reason, seconds, "row" | "encoded") per item."""
    store = CoefficientStore(store_root, settings)
    out: list[tuple[str, str, str | None, float, str]] = []
    rows, done = [], []
    for source, row_key, akey in items:
        t0 = time.perf_counter()
        if store.has(row_key):
            row, transform, how = np.asarray(store.load(row_key), dtype=np.float32), store.info(row_key).get("transform"), "row"
        else:
            try:
                row, tf = encode_mesh(source.load(), settings)
                transform, how = tf.to_dict(), "encoded"
            except MeshError as exc:
                store.write_failure(row_key, {"id": source.id, "source": source.label, "reason": exc.reason})
                out.append((source.id, akey, exc.reason, time.perf_counter() - t0, "encoded"))
                continue
            except ProceduralError:  # our generator's bug, not a bad mesh: stop the run, record nothing
                raise
            except Exception as exc:  # never let one mesh stop the run
                reason = f"{type(exc).__name__}: {exc}"
                store.write_failure(row_key, {"id": source.id, "source": source.label, "reason": reason})
                out.append((source.id, akey, reason, time.perf_counter() - t0, "encoded"))
                continue
        rows.append(row)
        done.append((source, row_key, akey, transform, time.perf_counter() - t0, how))
    if rows:
        t0 = time.perf_counter()
        alphas = project(np.stack(rows), np.load(basis_path, mmap_mode="r"))  # what _project_rows computes in full mode
        per_row = (time.perf_counter() - t0) / len(rows)
        for row, alpha, (source, row_key, akey, transform, seconds, how) in zip(rows, alphas, done):
            r64 = row.astype(np.float64)
            store.write_alpha(akey, alpha, {"id": source.id, "source": source.label, "row_key": row_key, "basis_sha256": basis_sha,
                                            "transform": transform, "seconds": seconds, "project_seconds": per_row,
                                            "sq_norm": float(np.dot(r64, r64)), "from": how})
            out.append((source.id, akey, None, seconds + per_row, how))
    return out


def _alpha_chunks(todo: list, m: int, workers: int) -> list[list]:
    """`todo` in chunks for `_alpha_task`: at most ALPHA_CHUNK_ROWS rows and ALPHA_CHUNK_BYTES of float32 rows
    each, and small enough that every worker gets about four."""
    per = max(1, min(ALPHA_CHUNK_ROWS, ALPHA_CHUNK_BYTES // (4 * max(1, m))))
    per = min(per, max(1, -(-len(todo) // (4 * max(1, workers)))))
    return [todo[i : i + per] for i in range(0, len(todo), per)]


def encode_alpha(
    sources: Sequence[ShapeSource],
    store: CoefficientStore,
    basis_path: str | Path,
    basis_sha: str | None = None,
    workers: int = 2,
    progress: bool = True,
    retry_failures: bool = False,
    client=None,
) -> AlphaReport:
    """α = C V of every source on the basis at `basis_path`, stored as α only (`CoefficientStore.write_alpha`).

    Resumable and content-keyed like `encode_sources`: an α is keyed by the shape's row key (encoder
    settings + source content) and the basis' sha256 (`basis_sha`, computed when not given), so an α
    of this basis is reused, one of another basis never. A shape whose full row is in the store is
    projected from it (nothing encoded); any other is encoded in a worker (local processes, or Dask
    tasks with `client`), projected there and its row dropped. The report counts each kind; the rows
    encoded again because their α was on another basis are logged as "basis changed: …"."""
    report = AlphaReport()
    basis_path = Path(basis_path).resolve()
    basis_sha = basis_sha or basis_digest(basis_path)
    if swept := store.sweep_temporaries():
        log.info("removed %d temporary file(s) of an interrupted encode under %s", swept, store.root)
    todo: list[tuple[ShapeSource, str, str]] = []
    kind: dict[str, str] = {}
    other: set[str] = set()
    for src in tqdm(sources, desc="α: index", disable=not progress or len(sources) < 2000, unit="shape"):
        row_key = store.key(src.fingerprint())
        akey = store.alpha_key(row_key, basis_sha)
        problem = store.alpha_problem(akey)
        if problem is None:
            report.keys[src.id] = akey
            report.reused += 1
            continue
        if problem != "missing":
            log.warning("re-computing the α of %s: its stored α is bad (%s)", src.label, problem)
        elif not retry_failures and src.path is not None and (rec := store.failure(row_key)) is not None:
            report.failures.append(rec)  # files only, as in encode_sources
            continue
        if store.has(row_key):
            kind[src.id] = "row"
        else:
            older = [b for b in store.alpha_bases(row_key) if b != basis_sha[:16]]
            kind[src.id] = "reencoded" if older else "encoded"
            other.update(older)
        todo.append((src, row_key, akey))
    counts = {k: sum(v == k for v in kind.values()) for k in ("row", "encoded", "reencoded")}
    report.other_bases = sorted(other)
    msg = (f"[encode] α on basis {basis_sha[:16]}: {report.reused} already stored, {counts['row']} to project from stored "
           f"full rows, {counts['encoded'] + counts['reencoded']} to encode")
    log.info(msg)
    if counts["reencoded"]:
        print(f"[encode] basis changed: {counts['reencoded']} rows outside the basis must be re-encoded (their α is stored for "
              f"basis {', '.join(report.other_bases[:3])}{' …' if len(report.other_bases) > 3 else ''}, this one is "
              f"{basis_sha[:16]}: another fit set or max_rank)")
    t0 = time.perf_counter()
    m = int(np.load(basis_path, mmap_mode="r").shape[0])
    chunks = _alpha_chunks(todo, m, workers)
    bar = tqdm(total=len(todo), desc=f"encode + project R={store.settings['resolution']}", disable=not progress, unit="mesh")
    by_id = {src.id: src for src, _, _ in todo}

    def handle(result: tuple[str, str, str | None, float, str], src: ShapeSource) -> None:
        sid, akey, reason, _, how = result
        if reason is None:
            report.keys[sid] = akey
            if how == "row":
                report.from_rows += 1
            elif kind.get(sid) == "reencoded":
                report.reencoded += 1
            else:
                report.encoded += 1
        else:
            report.failures.append({"id": sid, "source": src.label, "reason": reason})
            log.warning("skipped %s: %s", src.label, reason)
        bar.update(1)

    args = (str(store.root), store.settings, str(basis_path), basis_sha)
    if client is not None and todo and hasattr(client, "get") and not hasattr(client, "submit"):
        client = client.get()  # a LazyClient: start the cluster now that there is work
    if client is not None and todo:
        from spodify.pipeline.dask_backend import encode_alpha_on_dask

        encode_alpha_on_dask(client, chunks, store, _alpha_task, args, handle)
    elif workers and workers > 0 and len(chunks) > 1:
        context = get_context("fork" if platform.system() == "Linux" else "spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker) as pool:
            futures = {pool.submit(_alpha_task, chunk, *args): chunk for chunk in chunks}
            for fut in as_completed(futures):
                for result in fut.result():
                    handle(result, by_id[result[0]])
    else:
        for chunk in chunks:
            for result in _alpha_task(chunk, *args):
                handle(result, by_id[result[0]])
    bar.close()
    report.seconds = time.perf_counter() - t0
    order = {s.id: i for i, s in enumerate(sources)}
    report.keys = dict(sorted(report.keys.items(), key=lambda kv: order[kv[0]]))
    return report


def report_left_out(failures: Sequence[dict], total: int, label: str, limit: int = 50) -> str:
    """Print (and return) which shapes are not in the artifact and why; '' when none were left out.

    Called on every run that uses an artifact, built now or reused, so a rerun names the
    same dropped files as the first run (known failures are not recomputed, but still listed).
    """
    if not failures:
        return ""
    lines = [f"[encode] {label}: {total - len(failures)} of {total} shapes encoded, {len(failures)} left out:"]
    for rec in list(failures)[:limit]:
        lines.append(f"  {rec.get('source') or rec.get('id')}: {rec.get('reason')}")
    if len(failures) > limit:
        lines.append(f"  … and {len(failures) - limit} more (every one is listed in the artifact's report.json)")
    text = "\n".join(lines)
    print(text)
    return text


def report_artifact_left_out(artifact: SpectralArtifact) -> str:
    """`report_left_out` for an existing artifact, from the failures its build recorded in meta.json."""
    meta = artifact.meta
    failures = meta.get("failures", [])
    total = sum(int(meta.get(f"num_{s}", 0)) for s in SPLITS) + len(failures)
    return report_left_out(failures, total, f"artifact {artifact.root}")


def held_out_counts(n: int, validation_fraction: float, test_fraction: float) -> tuple[int, int]:
    """(validation, test) sizes for n shapes: round(fraction · n) each."""
    for name, f in (("data.validation_fraction", validation_fraction), ("data.test_fraction", test_fraction)):
        if not 0.0 <= f < 1.0:
            raise ValueError(f"{name} must lie in [0, 1), got {f}")
    if validation_fraction + test_fraction >= 1.0:
        raise ValueError(f"data.validation_fraction + data.test_fraction must stay below 1, got {validation_fraction} + {test_fraction}")
    return int(round(validation_fraction * n)), int(round(test_fraction * n))


def split_ids(ids: Sequence[str], validation_fraction: float, test_fraction: float, seed: int) -> tuple[list[str], list[str], list[str]]:
    """Deterministic (training candidates, validation, test) split of ids; each keeps the order of `ids`.

    One permutation of rng(seed): its first round(validation_fraction · n) entries are the
    validation split, the next round(test_fraction · n) the test split, the rest the training
    candidates (the fit and projected splits). The validation split is therefore the set that
    `heldout_fraction` held out before the named splits (same fraction, same seed).
    """
    n_val, n_test = held_out_counts(len(ids), validation_fraction, test_fraction)
    perm = np.random.default_rng(seed).permutation(len(ids))
    arr = np.asarray(ids, dtype=object)
    val, test = set(arr[perm[:n_val]].tolist()), set(arr[perm[n_val : n_val + n_test]].tolist())
    return [i for i in ids if i not in val and i not in test], [i for i in ids if i in val], [i for i in ids if i in test]


def split_ids_by_category(ids: Sequence[str], category_of: dict[str, str], validation_fraction: float, test_fraction: float,
                          seed: int) -> tuple[list[str], list[str], list[str]]:
    """`split_ids` within each category (the same fractions of each, one seeded permutation per
    category), the three lists in the order of `ids`. With one category it is `split_ids` exactly."""
    cats = list(dict.fromkeys(category_of[i] for i in ids))
    if len(cats) <= 1:
        return split_ids(ids, validation_fraction, test_fraction, seed)
    val: set[str] = set()
    test: set[str] = set()
    for c in cats:
        _, v, t = split_ids([i for i in ids if category_of[i] == c], validation_fraction, test_fraction, seed)
        val.update(v)
        test.update(t)
    return [i for i in ids if i not in val and i not in test], [i for i in ids if i in val], [i for i in ids if i in test]


def category_quotas(counts: Sequence[int], n: int, rule: str = "proportional") -> list[int]:
    """How many of n fit rows each category gives (counts: its training candidates), never more than it has.

    proportional: n · count / total by the largest remainder (ties to the earlier category);
    equal: n / K each (largest remainder), a category with fewer candidates gives them all and the
    rest is shared by the others in the same way. The quotas sum to min(n, total)."""
    counts = [int(c) for c in counts]
    n = min(int(n), sum(counts))
    if rule not in ("proportional", "equal"):
        raise ValueError(f"data.select_quota must be proportional, equal or none, got {rule!r}")
    quotas = [0] * len(counts)
    open_ = [k for k, c in enumerate(counts) if c > 0]
    left = n
    while left > 0 and open_:
        weights = [float(counts[k]) if rule == "proportional" else 1.0 for k in open_]
        raw = [left * w / sum(weights) for w in weights]
        give = [int(np.floor(r)) for r in raw]
        for j in sorted(range(len(open_)), key=lambda j: (-(raw[j] - give[j]), j))[: left - sum(give)]:
            give[j] += 1
        for j, k in enumerate(open_):
            take = min(give[j], counts[k] - quotas[k])
            quotas[k] += take
            left -= take
        open_ = [k for k in open_ if quotas[k] < counts[k]]
    return quotas


class _Override:
    """A data config with some keys replaced (`cfg_value` and attribute access see the new values)."""

    def __init__(self, base, **values) -> None:
        self._base, self._values = base, values

    def get(self, key, default=None):
        return self._values[key] if key in self._values else cfg_value(self._base, key, default)

    def __getattr__(self, key):
        if key.startswith("_"):
            raise AttributeError(key)
        return self._values[key] if key in self._values else getattr(self._base, key)


def select_fit_ids(candidates: list[str], data_cfg, store: CoefficientStore, keys: dict[str, str], art_dir: Path | None = None,
                   category_of: dict[str, str] | None = None) -> list[str]:
    """Which candidates fit the basis: all, a random subset, or cluster representatives.

    With several categories (category_of: id → category) and data.select_quota proportional|equal,
    each category gives its quota (`category_quotas`) of the fit rows, selected within it by the same
    rule (random: its own seeded draw; cluster: representatives of that category's shapes);
    select_quota=none selects across all categories at once, as for one."""
    mode = data_cfg.select
    if mode == "all":
        return candidates
    quota_rule = cfg_value(data_cfg, "select_quota", "proportional")
    cats = list(dict.fromkeys(category_of[c] for c in candidates)) if category_of else []
    if len(cats) > 1 and quota_rule != "none":
        return _select_per_category(candidates, data_cfg, store, keys, art_dir, category_of, cats, quota_rule)
    n = fit_count(data_cfg, len(candidates))  # select_n, or with null min(data.select_n_max, every candidate)
    if not 1 <= n <= len(candidates):
        raise ValueError(f"data.select={mode} needs 1 <= data.select_n <= {len(candidates)} (got {data_cfg.select_n})")
    if mode == "random":
        pick = set(np.random.default_rng(data_cfg.seed + 1).choice(len(candidates), size=n, replace=False).tolist())
        return [c for i, c in enumerate(candidates) if i in pick]
    if mode == "cluster":
        return cluster_fit_ids(candidates, data_cfg, store, keys, art_dir)
    raise ValueError(f"unknown data.select {mode!r}; choose all, random or cluster")


def _select_per_category(candidates: list[str], data_cfg, store: CoefficientStore, keys: dict[str, str], art_dir: Path | None,
                         category_of: dict[str, str], cats: list[str], quota_rule: str) -> list[str]:
    """`select_fit_ids` with per-category quotas: the union of each category's selection, in candidates' order."""
    n = fit_count(data_cfg, len(candidates))
    if not 1 <= n <= len(candidates):
        raise ValueError(f"data.select={data_cfg.select} needs 1 <= data.select_n <= {len(candidates)} (got {data_cfg.select_n})")
    members = {c: [i for i in candidates if category_of[i] == c] for c in cats}
    quotas = category_quotas([len(members[c]) for c in cats], n, quota_rule)
    chosen: set[str] = set()
    record: dict[str, dict] = {}
    for k, (c, q) in enumerate(zip(cats, quotas)):
        sub = members[c]
        if q == 0:
            picked: list[str] = []
        elif data_cfg.select == "random":
            pick = set(np.random.default_rng([int(data_cfg.seed) + 1, k]).choice(len(sub), size=q, replace=False).tolist())
            picked = [x for j, x in enumerate(sub) if j in pick]
        else:  # cluster: representatives of this category's shapes
            picked = cluster_fit_ids(sub, _Override(data_cfg, select_n=q), store, keys, None)
        chosen.update(picked)
        record[c] = {"candidates": len(sub), "quota": q, "ids": picked}
    if art_dir is not None:
        atomic_write_json(Path(art_dir) / "selection_per_category.json",
                          {"select": data_cfg.select, "select_quota": quota_rule, "select_n": n, "categories": record})
    return [c for c in candidates if c in chosen]


def cluster_fit_ids(
    candidates: list[str],
    data_cfg,
    store: CoefficientStore,
    keys: dict[str, str],
    art_dir: Path | None = None,
    *,
    n_points: int | None = None,
    n_eigenpairs: int | None = None,
    epsilon: float | str | None = None,
    cache_dir: str | Path | None = None,
    device=None,
    progress: bool = True,
) -> list[str]:
    """The `data.select=cluster` fit set: `data.select_n` representatives (`spodify.selection`), in candidates' order.

    Meshes are loaded from `list_sources(data_cfg)` (only for clouds not yet cached); clouds
    and the Chamfer matrix are cached under `cache_dir` (default `<store.root>/selection`).
    `data.select_points` (P), `data.select_eigenpairs` (k) and `data.select_bandwidth` (a number,
    "knn" or "median") set the selection (a config without them, selection's defaults); the
    keyword arguments win, and the artifact key (`artifact_dir_for`) covers the config's three. With `art_dir`, writes `selection.json` and `diffusion_map.png` there, and
    returns the ids of an existing `selection.json` whose inputs match without recomputing.
    """
    from spodify import selection

    n, seed = fit_count(data_cfg, len(candidates)), int(data_cfg.seed)
    n_points = int(n_points or cfg_value(data_cfg, "select_points", SELECTION_KEY_DEFAULTS["select_points"]))
    n_eigenpairs = int(n_eigenpairs or cfg_value(data_cfg, "select_eigenpairs", SELECTION_KEY_DEFAULTS["select_eigenpairs"]))
    epsilon = epsilon if epsilon is not None else cfg_value(data_cfg, "select_bandwidth", SELECTION_KEY_DEFAULTS["select_bandwidth"])
    if not 1 <= n <= len(candidates):
        raise ValueError(f"data.select=cluster needs 1 <= data.select_n <= {len(candidates)} (got {data_cfg.select_n})")
    cand_keys = [keys[c] for c in candidates]
    _, digest = selection.selection_inputs(cand_keys, n, seed, n_points, n_eigenpairs, epsilon)
    sel_path = Path(art_dir) / "selection.json" if art_dir is not None else None
    if sel_path is not None:
        prev = read_json(sel_path, default={})
        if prev.get("inputs_digest") == digest and prev.get("candidates") == list(candidates):
            log.info("selection: reusing %s", sel_path)
            return list(prev["ids"])
    if n == len(candidates):
        if sel_path is not None:
            atomic_write_json(sel_path, {"ids": list(candidates), "candidates": list(candidates), "inputs_digest": digest,
                                         "note": "select_n equals the number of candidates: all selected"})
        return list(candidates)

    by_id: dict | None = None

    def load(i: int):
        nonlocal by_id
        if by_id is None:
            by_id = {s.id: s for s in list_sources(data_cfg)}
        return by_id[candidates[i]].load()

    root = Path(cache_dir) if cache_dir is not None else Path(store.root) / "selection"
    sel = selection.select_representatives(candidates, cand_keys, load, n, seed, n_points, n_eigenpairs, epsilon,
                                           cache_dir=root, device=device, progress=progress)
    if sel_path is not None:
        atomic_write_json(sel_path, sel.to_json())
        from spodify.viz.pictures import plot_diffusion_map

        dmap = sel.result.dmap
        try:
            plot_diffusion_map(dmap.coordinates, sel.result.labels, sel.result.representatives, Path(art_dir) / "diffusion_map.png",
                               eigenvalues=dmap.eigenvalues)
        except Exception as exc:  # a picture never stops an artifact
            log.warning("selection: diffusion_map.png not written: %s", exc)
    return sel.ids


def fit_rank_bound(data_cfg, encoder_cfg) -> int:
    """The largest basis rank a data + encoder config can give, known before anything is encoded.

    rank ≤ min(shapes that fit the basis, encoder.max_rank), where the fit shapes are the
    sources minus the validation and test splits (`spodify.config.training_candidates`), or `fit_count` of
    them. Meshes that fail to encode (or duplicates) only lower it; `SpectralDataModule.setup`
    checks the real rank.
    """
    n_cand = training_candidates(len(list_sources(data_cfg)), data_cfg.validation_fraction, data_cfg.test_fraction)
    return max(0, min(n_cand, fit_count(data_cfg, n_cand), int(encoder_cfg.max_rank)))


def check_d_fits(d: int, data_cfg, encoder_cfg) -> None:
    """Fail before encoding when d exceeds `fit_rank_bound`, saying which setting to change
    (`spodify.config.d_fit_problem`, which validate_config also runs on procedural data)."""
    why = d_fit_problem(d, data_cfg, encoder_cfg, len(list_sources(data_cfg)))
    if why is not None:
        raise ValueError(why)


def _library_versions() -> dict:
    import point_cloud_utils
    import pywt
    import scipy
    import skimage

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pywavelets": pywt.__version__,
        "trimesh": trimesh.__version__,
        "scikit-image": skimage.__version__,
        "point-cloud-utils": getattr(point_cloud_utils, "__version__", "unknown"),
    }


def prepare_artifact(data_cfg, encoder_cfg, cache_dir: str | Path, progress: bool = True) -> Path:
    """Build (or reuse) the spectral artifact for a data and encoder config; returns its directory.

    Steps: list sources → split held-out shapes → encode every shape into the store
    (parallel, resumable, bad meshes reported) → select the fit shapes → SVD at
    rank min(n, max_rank) → project the rest → write artifact + diagnostics.
    The directory name hashes every input, so a changed setting never reuses it.
    """
    from spodify.pipeline.dask_backend import encoder_client

    with encoder_client(encoder_cfg) as lazy:  # starts a Dask client only if there is work (backend=dask)
        return _prepare_artifact(data_cfg, encoder_cfg, Path(cache_dir).resolve(), progress, lazy)


def _prepare_artifact(data_cfg, encoder_cfg, cache_dir: Path, progress: bool, lazy) -> Path:
    if store_mode(encoder_cfg) == "alpha":
        return _prepare_artifact_alpha(data_cfg, encoder_cfg, cache_dir, progress, lazy)
    sources = list_sources(data_cfg)
    store = store_for(encoder_cfg, cache_dir)
    report = encode_sources(sources, store, workers=encoder_cfg.workers, progress=progress, client=lazy)
    ok = [s.id for s in sources if s.id in report.keys]
    report_left_out(report.failures, len(sources), f"data '{data_cfg.name}'")
    if not ok:
        raise RuntimeError(f"no shape of data '{data_cfg.name}' could be encoded; first failures: {report.failures[:3]}")
    labels = ShapeLabels.of(sources)
    candidates, validation, test = split_ids_by_category(ok, labels.category_of, data_cfg.validation_fraction,
                                                         data_cfg.test_fraction, data_cfg.seed)
    art_dir = artifact_dir_for(cache_dir, data_cfg, encoder_cfg, store.settings, {
        "candidates": [report.keys[i] for i in candidates],
        "validation": [report.keys[i] for i in validation],
        "test": [report.keys[i] for i in test],
    }, labels.key_part(ok))
    return _build_once(art_dir, lambda: _build_artifact(art_dir, data_cfg, encoder_cfg, store, report, ok, candidates,
                                                        validation, test, progress, lazy, labels))


def _build_once(art_dir: Path, build: Callable[[], None], on_reuse: Callable[[], None] = lambda: None) -> Path:
    """Reuse a complete artifact at art_dir, or `build()` it, one builder per artifact: another process building
    the same one holds the lock; when it is released the artifact is complete and reused (or a killed builder's
    partial files are rebuilt). `on_reuse` runs whenever the artifact is reused (e.g. to report its failures)."""
    if artifact_is_complete(art_dir):
        log.info("artifact %s: reused", art_dir)
        on_reuse()
        return art_dir
    art_dir.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(art_dir.parent / f".{art_dir.name}.lock"):
        if artifact_is_complete(art_dir):
            log.info("artifact %s: reused (built by another process meanwhile)", art_dir)
            on_reuse()
            return art_dir
        build()
    log.info("artifact %s: built", art_dir)
    return art_dir


def _prepare_artifact_alpha(data_cfg, encoder_cfg, cache_dir: Path, progress: bool, lazy) -> Path:
    """`_prepare_artifact` with store_projected=alpha: the splits and the fit set are chosen from the store keys
    before anything is encoded (a shape's α needs the basis, the basis its fit rows), so the splits are drawn
    over every listed shape and one that fails to encode drops out of its split afterwards."""
    sources = list_sources(data_cfg)
    store = store_for(encoder_cfg, cache_dir)
    keys = {s.id: store.key(s.fingerprint()) for s in tqdm(sources, desc="encode: keys", disable=not progress or len(sources) < 2000)}
    ids = [s.id for s in sources]
    if not ids:
        raise RuntimeError(f"data '{data_cfg.name}' lists no shapes")
    labels = ShapeLabels.of(sources)
    candidates, validation, test = split_ids_by_category(ids, labels.category_of, data_cfg.validation_fraction,
                                                         data_cfg.test_fraction, data_cfg.seed)
    art_dir = artifact_dir_for(cache_dir, data_cfg, encoder_cfg, store.settings, {
        "candidates": [keys[i] for i in candidates],
        "validation": [keys[i] for i in validation],
        "test": [keys[i] for i in test],
    }, labels.key_part(ids))
    return _build_once(
        art_dir,
        lambda: _build_artifact_alpha(art_dir, data_cfg, encoder_cfg, store, sources, keys, candidates, validation, test,
                                      progress, lazy, labels),
        on_reuse=lambda: report_left_out(read_json(art_dir / "meta.json", default={}).get("failures", []), len(sources),
                                         f"data '{data_cfg.name}'"),
    )


def _loadable_candidates(candidates: list[str], data_cfg, store: CoefficientStore, keys: dict[str, str],
                         by_id: dict[str, ShapeSource], progress: bool) -> list[str]:
    """select=cluster in alpha mode: the candidates whose surface cloud can be sampled, sampled now into the cache
    the selection reads (`cluster_fit_ids`: <store>/selection/clouds), so no mesh is loaded twice. In full mode the
    candidates are the encoded shapes; here nothing is encoded yet, and one unreadable mesh must not stop the
    selection: it is left out of the selection (and fails with its reason when it is encoded)."""
    from spodify import selection

    n_points = int(cfg_value(data_cfg, "select_points", SELECTION_KEY_DEFAULTS["select_points"]))
    root = Path(store.root) / "selection" / "clouds"
    out = []
    for c in tqdm(candidates, desc="selection: clouds", disable=not progress, unit="mesh"):
        key = keys[c]
        if (root / str(n_points) / key[:2] / f"{key}.npy").exists():
            out.append(c)
            continue
        try:
            mesh = by_id[c].load()
            selection.surface_clouds([key], lambda i: mesh, n_points, cache_dir=root, progress=False)
        except ProceduralError:
            raise
        except Exception as exc:  # noqa: BLE001 — reported, never a stop
            log.warning("selection: %s left out: %s", by_id[c].label, getattr(exc, "reason", None) or exc)
            continue
        out.append(c)
    return out


def _fit_or_reuse_basis(art_dir: Path, X, store: CoefficientStore, max_rank: int, client, progress: bool
                        ) -> tuple[SpectralBasis, str, bool]:
    """The basis of the fit rows X and its sha256: the one an interrupted build of this artifact finished
    (basis_state.json names its fit rows, max_rank and sha256; the files must still hash to it), else a new
    SVD whose basis, α and σ are written at once, basis_state.json last. Reusing it keeps a resumed build on
    the same basis (the same bits), so the α rows the killed build stored are reused, not encoded again."""
    basis_path, state_path = art_dir / "basis.npy", art_dir / "basis_state.json"
    inputs = {"fit_rows": hashlib.sha256(",".join(X.keys).encode()).hexdigest(), "n": X.shape[0], "m": X.shape[1],
              "max_rank": int(max_rank)}
    state = read_json(state_path, default={})
    files = [basis_path, art_dir / "features.npy", art_dir / "singular_values.npy"]
    if state.get("inputs") == inputs and all(f.exists() for f in files) and basis_digest(basis_path) == state.get("basis_sha256"):
        V = np.load(basis_path, mmap_mode="r")
        features, sigma = np.load(files[1]), np.load(files[2])
        if features.shape == (X.shape[0], V.shape[1]) and sigma.shape == (V.shape[1],):
            log.info("basis of an interrupted build taken over: %s (%s)", basis_path, state["basis_sha256"][:16])
            return SpectralBasis(features=features, singular_values=sigma, basis=V), state["basis_sha256"], True
    state_path.unlink(missing_ok=True)
    basis = _fit_basis(X, store, max_rank, basis_path, client, progress)
    sha = basis_digest(basis_path)
    atomic_save_npy(files[1], np.asarray(basis.features, dtype=np.float64))
    atomic_save_npy(files[2], np.asarray(basis.singular_values, dtype=np.float64))
    atomic_write_json(state_path, {"inputs": inputs, "basis_sha256": sha})
    return SpectralBasis(features=np.load(files[1]), singular_values=np.load(files[2]), basis=basis.basis), sha, False


def _build_artifact_alpha(art_dir: Path, data_cfg, encoder_cfg, store: CoefficientStore, sources: Sequence[ShapeSource],
                          keys: dict[str, str], candidates: list[str], validation: list[str], test: list[str], progress: bool,
                          lazy, labels: ShapeLabels) -> None:
    """Select, encode the fit rows in full, fit the basis, encode and project every other shape as α only, write
    the artifact (the same files as full mode; meta records the storage) and its reports."""
    art_dir.mkdir(parents=True, exist_ok=True)
    by_id = {s.id: s for s in sources}
    pool = _loadable_candidates(candidates, data_cfg, store, keys, by_id, progress) if data_cfg.select == "cluster" else candidates
    wanted = select_fit_ids(pool, data_cfg, store, keys, art_dir, labels.category_of)
    alpha_only = [i for i in wanted if not store.has(keys[i]) and store.alpha_bases(keys[i])]
    if alpha_only:
        print(f"[encode] fit set changed: {len(alpha_only)} fit rows must be encoded in full (the store keeps them as α only)")
    fit_report = encode_sources([by_id[i] for i in wanted], store, workers=encoder_cfg.workers, progress=progress, client=lazy)
    fit_ids = [i for i in wanted if i in fit_report.keys]
    if not fit_ids:
        raise RuntimeError(f"no fit shape of data '{data_cfg.name}' could be encoded; first failures: {fit_report.failures[:3]}")
    X = store.matrix([keys[i] for i in fit_ids])
    t0 = time.perf_counter()
    client = lazy.get()
    basis, basis_sha, basis_reused = _fit_or_reuse_basis(art_dir, X, store, encoder_cfg.max_rank, client, progress)
    svd_seconds = time.perf_counter() - t0
    chosen = set(wanted)
    outside = {"projected": [c for c in candidates if c not in chosen], "validation": validation, "test": test}
    alpha_report = encode_alpha([by_id[i] for name in outside for i in outside[name]], store, art_dir / "basis.npy", basis_sha,
                                workers=encoder_cfg.workers, progress=progress, client=client)
    failures = fit_report.failures + alpha_report.failures
    report_left_out(failures, len(sources), f"data '{data_cfg.name}'")
    split_of = {"fit": fit_ids, **{name: [i for i in lst if i in alpha_report.keys] for name, lst in outside.items()}}
    r = basis.singular_values.shape[0]
    splits = {}
    for name in SPLITS[1:]:
        alpha = np.stack([store.load_alpha(alpha_report.keys[i]) for i in split_of[name]]) if split_of[name] else np.zeros((0, r))
        if alpha.shape != (len(split_of[name]), r):
            raise RuntimeError(f"{name} split: stored α have shape {alpha.shape}, the basis has rank {r}")
        splits[name] = (alpha, split_of[name])
    ok = [i for i in (s.id for s in sources) if i in set(fit_ids) or i in alpha_report.keys]
    report = EncodeReport(keys={i: keys[i] for i in ok}, failures=failures, computed=fit_report.computed + alpha_report.encoded
                          + alpha_report.reencoded, reused=fit_report.reused + alpha_report.reused + alpha_report.from_rows,
                          seconds=fit_report.seconds + alpha_report.seconds)
    meta = _artifact_meta(data_cfg, encoder_cfg, store, report, ok, split_of)
    meta["store_projected"] = "alpha"
    meta["basis_sha256"] = basis_sha
    meta["alpha_keys"] = {name: [alpha_report.keys[i] for i in split_of[name]] for name in SPLITS[1:]}
    meta["storage"] = _storage_record(store, len(fit_ids), sum(len(split_of[n]) for n in SPLITS[1:]), r)
    if labels is not None:
        meta["categories"] = list(labels.categories)
        meta["labels"] = {name: labels.indices(split_of[name]) for name in SPLITS}
    meta["svd_seconds"], meta["encode_seconds"] = svd_seconds, report.seconds
    meta["created"], meta["versions"] = datetime.now(timezone.utc).isoformat(timespec="seconds"), _library_versions()
    artifact = save_artifact(art_dir, basis, fit_ids, meta, splits)
    extra = {"store_projected": "alpha", "basis_sha256": basis_sha, "basis_reused_from_interrupted_build": basis_reused,
             "fit_rows": {"computed": fit_report.computed, "reused": fit_report.reused, "were_alpha_only": len(alpha_only)},
             "alpha_rows": alpha_report.summary()}
    _write_reports(artifact, X, encoder_cfg, report, progress, extra)


def _storage_record(store: CoefficientStore, n_fit: int, n_alpha: int, rank: int) -> dict:
    """meta.json's "storage": what this artifact's rows take in the store (fit rows in full, the others as α)."""
    m = int(np.prod(lowpass_shape(store.settings["resolution"], store.settings["wavelet"], store.settings["wavelet_mode"])))
    return {"fit_rows": "full", "rows_outside_the_basis": "alpha", "fit_row_floats": m, "alpha_floats": rank,
            "fit_row_dtype": "float32", "alpha_dtype": "float64", "num_full_rows": n_fit, "num_alpha_rows": n_alpha,
            "array_bytes": n_fit * 4 * m + n_alpha * 8 * rank, "full_mode_array_bytes": (n_fit + n_alpha) * 4 * m}


@dataclass
class ShapeLabels:
    """Each shape's category (`ShapeSource.category`) and the data's category names in label order
    (`spodify.data.sources.category_names`): label k is categories[k]."""

    categories: list[str]
    category_of: dict[str, str]

    @classmethod
    def of(cls, sources: Sequence[ShapeSource]) -> "ShapeLabels":
        return cls(category_names(list(sources)), {s.id: s.category for s in sources})

    @property
    def several(self) -> bool:
        return len(self.categories) > 1

    def indices(self, ids: Sequence[str]) -> list[int]:
        index = {c: k for k, c in enumerate(self.categories)}
        return [index[self.category_of[i]] for i in ids]

    def key_part(self, ids: Sequence[str]) -> dict | None:
        """What the artifact key adds for labels: nothing with one category (the single-family artifacts keep
        their directories), else the names and every shape's label (a file moved to another subfolder keeps
        its row key but changes its label)."""
        if not self.several:
            return None
        return {"categories": list(self.categories), "labels": self.indices(ids)}


def _build_artifact(art_dir: Path, data_cfg, encoder_cfg, store: CoefficientStore, report: EncodeReport, ok: list[str],
                    candidates: list[str], validation: list[str], test: list[str], progress: bool, lazy,
                    labels: ShapeLabels | None = None) -> None:
    """Select the fit shapes among the candidates, fit the basis, project the other splits, write the artifact
    and its reports into art_dir."""
    art_dir.mkdir(parents=True, exist_ok=True)
    fit_ids = select_fit_ids(candidates, data_cfg, store, report.keys, art_dir, labels.category_of if labels is not None else None)
    chosen = set(fit_ids)
    split_of = {"fit": fit_ids, "projected": [c for c in candidates if c not in chosen], "validation": validation, "test": test}
    X = store.matrix([report.keys[i] for i in fit_ids])
    t0 = time.perf_counter()
    client = lazy.get()
    basis = _fit_basis(X, store, encoder_cfg.max_rank, art_dir / "basis.npy", client, progress)
    svd_seconds = time.perf_counter() - t0
    splits = {
        name: (_project_rows(store, [report.keys[i] for i in split_of[name]], basis, art_dir / "basis.npy", client, progress), split_of[name])
        for name in SPLITS[1:]
    }

    meta = _artifact_meta(data_cfg, encoder_cfg, store, report, ok, split_of)
    meta["store_projected"] = "full"
    if labels is not None:  # the category of every row, per split (spodify.encoder.artifact: SpectralArtifact.labels)
        meta["categories"] = list(labels.categories)
        meta["labels"] = {name: labels.indices(split_of[name]) for name in SPLITS}
    meta["svd_seconds"], meta["encode_seconds"] = svd_seconds, report.seconds
    meta["created"], meta["versions"] = datetime.now(timezone.utc).isoformat(timespec="seconds"), _library_versions()
    artifact = save_artifact(art_dir, basis, fit_ids, meta, splits)
    _write_reports(artifact, X, encoder_cfg, report, progress)


# The cluster selection's settings in the artifact key, with the value a config without them means
# (spodify.selection's defaults, which DataConfig's equal).
SELECTION_KEY_DEFAULTS = {"select_points": 2048, "select_eigenpairs": 64, "select_bandwidth": "knn"}
# Config fields the artifact key leaves out on purpose, each with why (tests/test_cache_keys.py fails on a
# DataConfig / EncoderConfig field that is neither in the key nor here).
ARTIFACT_KEY_IGNORES = {
    "data.name": "in the directory name itself (<name>-R<res>-<hash>)",
    "data.source": "chooses the shapes: their row keys (settings + file content) are in the key",
    "data.family": "chooses the shapes: their row keys are in the key",
    "data.num_shapes": "chooses the shapes: their row keys are in the key",
    "data.root": "chooses the shapes: their row keys are in the key",
    "data.categories": "chooses the shapes: their row keys are in the key",
    "data.split": "chooses the shapes: their row keys are in the key",
    "data.max_shapes": "chooses the shapes: their row keys are in the key",
    "data.families": "chooses the shapes: their row keys are in the key (and with several categories their labels)",
    "data.roots": "chooses the shapes: their row keys are in the key (and with several categories their labels)",
    "data.select_n_max": "caps select_n=null only: the resolved fit count is in the key (a cap above the candidates changes nothing)",
    "data.select_quota": "in the key with several categories (labels given), where it shares the fit rows; irrelevant with one",
    "data.validation_fraction": "splits the shapes: the keys of each split are in the key",
    "data.test_fraction": "splits the shapes: the keys of each split are in the key",
    "encoder.workers": "how many processes encode, not what they compute",
    "encoder.backend": "where encoding and the SVD run, not what they compute",
    "encoder.scheduler": "where encoding and the SVD run, not what they compute",
    "encoder.pictures": "PNGs written beside the artifact, not part of it",
}


def artifact_dir_for(cache_dir: Path, data_cfg, encoder_cfg, settings: dict, split_keys: dict[str, list[str]],
                     labels: dict | None = None) -> Path:
    """<cache>/artifacts/<data>-R<res>-<hash>: the hash covers the row settings, the rank cap, the
    selection rule and the store keys of every split (`split_keys`: training candidates,
    validation, test), so a changed input never reuses a directory. With several categories
    (`labels`: `ShapeLabels.key_part`) also the labels and data.select_quota; with one, nothing
    more (the key of every single-family artifact is what it was)."""
    base_key = {
        "layout": "named-splits",
        "settings": settings,
        "max_rank": encoder_cfg.max_rank,
        # the resolved count: select_n=null and the number it stands for share an artifact
        "select": [data_cfg.select, fit_count(data_cfg, len(split_keys["candidates"])) if data_cfg.select != "all" else data_cfg.select_n,
                   data_cfg.seed],
        "selection": [cfg_value(data_cfg, k, d) for k, d in SELECTION_KEY_DEFAULTS.items()],
        **{name: list(keys) for name, keys in sorted(split_keys.items())},
    }
    if labels is not None:
        base_key["labels"] = labels
        base_key["select_quota"] = cfg_value(data_cfg, "select_quota", "proportional")
    mode = cfg_value(encoder_cfg, "store_projected", "full")
    if str(getattr(mode, "value", mode)) != "full":  # alpha splits every listed shape; full-mode keys stay what they were
        base_key["store_projected"] = str(getattr(mode, "value", mode))
    art_key = hashlib.sha256(json.dumps(base_key, sort_keys=True).encode()).hexdigest()[:12]
    return cache_dir / "artifacts" / f"{data_cfg.name}-R{settings['resolution']}-{art_key}"


def _fit_basis(X, store: CoefficientStore, max_rank: int, basis_out: Path, client, progress: bool):
    """The SVD of the fit rows X (streamed; as Dask tasks with a client), V written to basis_out."""
    if client is not None:
        from spodify.pipeline.dask_backend import fit_spectral_basis_dask

        return fit_spectral_basis_dask(client, store, X.keys, max_rank=max_rank, basis_out=basis_out, progress=progress)
    return fit_spectral_basis(X.columns, n=X.shape[0], m=X.shape[1], max_rank=max_rank, basis_out=basis_out, progress=progress)


def _project_rows(store: CoefficientStore, keys: list[str], basis, basis_path: Path, client, progress: bool) -> np.ndarray:
    """α = C V of rows that did not fit the basis (one split), in blocks of rows (50k ShapeNet rows at R = 256 are 440 GB)."""
    if not keys:
        return np.zeros((0, basis.singular_values.shape[0]))
    H = store.matrix(keys)
    if client is not None:
        from spodify.pipeline.dask_backend import project_dask

        return project_dask(client, store, H.keys, basis_path, progress=progress)
    return np.concatenate([project(H.rows(a, b), basis.basis) for a, b in column_blocks(H.shape[0], 256)])


def _artifact_meta(data_cfg, encoder_cfg, store: CoefficientStore, report: EncodeReport, ok: list[str],
                   split_of: dict[str, list[str]]) -> dict:
    """meta.json's record of what built the artifact: configs, row settings, splits (sizes, row keys), failures."""
    settings = store.settings
    return {
        "data": {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in as_dict(data_cfg).items()},
        "encoder": as_dict(encoder_cfg),
        "row_settings": settings,
        "coeff_shape": list(lowpass_shape(settings["resolution"], settings["wavelet"], settings["wavelet_mode"])),
        "resolution": settings["resolution"],
        "limiter": settings["limiter"],
        "max_rank": encoder_cfg.max_rank,
        **{f"num_{name}": len(split_of[name]) for name in SPLITS},
        "store": str(store.root),
        "row_keys": {name: [report.keys[i] for i in split_of[name]] for name in SPLITS},
        "data_hash": hashlib.sha256("".join(report.keys[i] for i in ok).encode()).hexdigest()[:16],
        "failures": report.failures,
    }


def _write_reports(artifact: SpectralArtifact, X, encoder_cfg, report: EncodeReport, progress: bool, extra: dict | None = None) -> None:
    """Beside the artifact: the diagnostics (spectrum, error vs d), the pictures, report.json."""
    from spodify.viz.diagnostics import write_diagnostics

    write_diagnostics(artifact, X, progress=progress)
    if getattr(encoder_cfg, "pictures", True):
        from spodify.viz.pictures import write_artifact_pictures

        write_artifact_pictures(artifact)  # basis.png, alpha_pca.png, alpha_tsne.png; never raises
    atomic_write_json(Path(artifact.root) / "report.json",
                      {"failures": report.failures, "computed": report.computed, "reused": report.reused, **(extra or {})})
