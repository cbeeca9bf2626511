"""The encoder over a data set: sources → coefficient store → (selection) → SVD → spectral artifact.

    sources ─► encode_mesh each (spodify.encoder.encode; parallel processes or Dask tasks) ─► store rows
    shapes ─► split_ids: training candidates, validation, test (one seeded permutation)
    training candidates ─► select_fit_ids: fit | projected
    store rows of the fit split ─► SVD ─► artifact (α = UΣ, σ, V); projected, validation, test ─► α = C V
    then diagnostics, pictures (spodify.viz) and report.json beside the artifact

Entry points:
  encode_sources(sources, store, ...)             many meshes → store rows (parallel, resumable;
                                                  processes here or tasks on Dask, see spodify.pipeline.dask_backend)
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
from typing import Sequence

import numpy as np
import trimesh
from filelock import FileLock
from tqdm.auto import tqdm

from spodify.config import as_dict, cfg_value, d_fit_problem, fit_count, training_candidates
from spodify.data.meshio import MeshError
from spodify.data.procedural import ProceduralError
from spodify.data.sources import ShapeSource, list_sources
from spodify.encoder.artifact import SPLITS, SpectralArtifact, artifact_is_complete, save_artifact
from spodify.encoder.basis import column_blocks, fit_spectral_basis, project
from spodify.encoder.encode import encode_mesh, store_for
from spodify.encoder.store import CoefficientStore
from spodify.encoder.wavelet import lowpass_shape
from spodify.io import atomic_write_json, read_json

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
    os.environ["OMP_NUM_THREADS"] = "1"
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


def select_fit_ids(candidates: list[str], data_cfg, store: CoefficientStore, keys: dict[str, str], art_dir: Path | None = None) -> list[str]:
    """Which candidates fit the basis: all, a random subset, or cluster representatives."""
    mode = data_cfg.select
    if mode == "all":
        return candidates
    n = fit_count(data_cfg, len(candidates))  # select_n, or with null min(DEFAULT_SELECT_N, every candidate)
    if not 1 <= n <= len(candidates):
        raise ValueError(f"data.select={mode} needs 1 <= data.select_n <= {len(candidates)} (got {data_cfg.select_n})")
    if mode == "random":
        pick = set(np.random.default_rng(data_cfg.seed + 1).choice(len(candidates), size=n, replace=False).tolist())
        return [c for i, c in enumerate(candidates) if i in pick]
    if mode == "cluster":
        return cluster_fit_ids(candidates, data_cfg, store, keys, art_dir)
    raise ValueError(f"unknown data.select {mode!r}; choose all, random or cluster")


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
    sources = list_sources(data_cfg)
    store = store_for(encoder_cfg, cache_dir)
    report = encode_sources(sources, store, workers=encoder_cfg.workers, progress=progress, client=lazy)
    ok = [s.id for s in sources if s.id in report.keys]
    report_left_out(report.failures, len(sources), f"data '{data_cfg.name}'")
    if not ok:
        raise RuntimeError(f"no shape of data '{data_cfg.name}' could be encoded; first failures: {report.failures[:3]}")
    candidates, validation, test = split_ids(ok, data_cfg.validation_fraction, data_cfg.test_fraction, data_cfg.seed)
    art_dir = artifact_dir_for(cache_dir, data_cfg, encoder_cfg, store.settings, {
        "candidates": [report.keys[i] for i in candidates],
        "validation": [report.keys[i] for i in validation],
        "test": [report.keys[i] for i in test],
    })
    if artifact_is_complete(art_dir):
        log.info("artifact %s: reused", art_dir)
        return art_dir
    art_dir.parent.mkdir(parents=True, exist_ok=True)
    # One builder per artifact: another process building the same one holds the lock; when it is
    # released, the artifact is complete and reused (or a killed builder's partial files are rebuilt).
    with FileLock(art_dir.parent / f".{art_dir.name}.lock"):
        if artifact_is_complete(art_dir):
            log.info("artifact %s: reused (built by another process meanwhile)", art_dir)
            return art_dir
        _build_artifact(art_dir, data_cfg, encoder_cfg, store, report, ok, candidates, validation, test, progress, lazy)
    log.info("artifact %s: built", art_dir)
    return art_dir


def _build_artifact(art_dir: Path, data_cfg, encoder_cfg, store: CoefficientStore, report: EncodeReport, ok: list[str],
                    candidates: list[str], validation: list[str], test: list[str], progress: bool, lazy) -> None:
    """Select the fit shapes among the candidates, fit the basis, project the other splits, write the artifact
    and its reports into art_dir."""
    art_dir.mkdir(parents=True, exist_ok=True)
    fit_ids = select_fit_ids(candidates, data_cfg, store, report.keys, art_dir)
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
    "data.validation_fraction": "splits the shapes: the keys of each split are in the key",
    "data.test_fraction": "splits the shapes: the keys of each split are in the key",
    "encoder.workers": "how many processes encode, not what they compute",
    "encoder.backend": "where encoding and the SVD run, not what they compute",
    "encoder.scheduler": "where encoding and the SVD run, not what they compute",
    "encoder.pictures": "PNGs written beside the artifact, not part of it",
}


def artifact_dir_for(cache_dir: Path, data_cfg, encoder_cfg, settings: dict, split_keys: dict[str, list[str]]) -> Path:
    """<cache>/artifacts/<data>-R<res>-<hash>: the hash covers the row settings, the rank cap, the
    selection rule and the store keys of every split (`split_keys`: training candidates,
    validation, test), so a changed input never reuses a directory."""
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


def _write_reports(artifact: SpectralArtifact, X, encoder_cfg, report: EncodeReport, progress: bool) -> None:
    """Beside the artifact: the diagnostics (spectrum, error vs d), the pictures, report.json."""
    from spodify.viz.diagnostics import write_diagnostics

    write_diagnostics(artifact, X, progress=progress)
    if getattr(encoder_cfg, "pictures", True):
        from spodify.viz.pictures import write_artifact_pictures

        write_artifact_pictures(artifact)  # basis.png, alpha_pca.png, alpha_tsne.png; never raises
    atomic_write_json(Path(artifact.root) / "report.json", {"failures": report.failures, "computed": report.computed, "reused": report.reused})
