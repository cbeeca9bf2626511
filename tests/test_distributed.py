"""The Dask backend on a real LocalCluster (2 worker processes): same store rows and basis as
the local path, resumable, and a worker killed mid-task loses and duplicates no row."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import cloudpickle  # a dependency of distributed
import distributed  # the dev extra installs it: a missing one is an error, not a skip
import numpy as np
import pytest

from spodify.config import DataConfig, EncoderConfig  # noqa: E402
from spodify.data.sources import ShapeSource, procedural_sources  # noqa: E402
from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.basis import fit_spectral_basis  # noqa: E402
from spodify.encoder.encode import encode_mesh, store_for
from spodify.encoder.store import CoefficientStore  # noqa: E402
from spodify.pipeline.dask_backend import LazyClient, fit_spectral_basis_dask  # noqa: E402
from spodify.pipeline.prepare import encode_sources, prepare_artifact  # noqa: E402

R = 16
N = 6
BLOCK = 128  # columns per block: m = 10³ at R = 16 (coif1) → 8 column blocks, so the tree sum has depth 3

# The workers unpickle CrashOnceSource by value (they need not import this test module).
cloudpickle.register_pickle_by_value(sys.modules[__name__])


@dataclass(frozen=True)
class CrashOnceSource(ShapeSource):
    """A procedural source whose first load kills the worker process (os._exit), like an OOM kill."""

    flag: str = ""

    def load(self):
        if not os.path.exists(self.flag):
            Path(self.flag).write_text("crashed once")
            os._exit(17)
        return super().load()


@dataclass(frozen=True)
class WriteThenCrashSource(ShapeSource):
    """The first load writes this shape's row into the store itself, then kills the worker:
    a worker that dies after the atomic write but before telling the scheduler."""

    flag: str = ""
    store_root: str = ""

    def load(self):
        mesh = super().load()
        if not os.path.exists(self.flag):
            Path(self.flag).write_text("wrote, then crashed")
            settings = json.loads((Path(self.store_root) / "settings.json").read_text())
            store = CoefficientStore(self.store_root, settings)
            row, transform = encode_mesh(mesh, settings)
            store.write(store.key(self.fingerprint()), row, {"id": self.id, "source": self.label, "transform": transform.to_dict()})
            os._exit(17)
        return mesh


def _row_files(store) -> list[Path]:
    """The valid row files of a store (atomic writes' temporaries start with '.')."""
    return sorted(p for p in (store.root / "rows").rglob("*.npy") if not p.name.startswith("."))


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, env={"OMP_NUM_THREADS": "1"}
    )
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The local path: N chairs encoded in this process and the local basis of their rows."""
    store = store_for(EncoderConfig(resolution=R), tmp_path_factory.mktemp("local"))
    sources = procedural_sources("chairs", N, 0)
    report = encode_sources(sources, store, workers=0, progress=False)
    assert report.computed == N and not report.failures
    X = store.matrix(list(report.keys.values()))
    basis = fit_spectral_basis(X.columns, n=X.shape[0], m=X.shape[1], block_columns=BLOCK, progress=False)
    rows = {k: np.array(store.load(k)) for k in report.keys.values()}
    return sources, report, rows, basis


def _assert_same_rows(store, report, reference_rows) -> None:
    assert set(report.keys.values()) == set(reference_rows)
    assert len(_row_files(store)) == len(reference_rows)  # no row lost, none extra
    for key, row in reference_rows.items():
        np.testing.assert_allclose(store.load(key), row, rtol=0, atol=1e-6)


def test_dask_encoding_and_basis_equal_the_local_path(client, reference, tmp_path):
    sources, ref_report, ref_rows, ref_basis = reference
    assert len(client.scheduler_info()["workers"]) == 2
    store = store_for(EncoderConfig(resolution=R), tmp_path)
    report = encode_sources(sources, store, client=client, progress=False)
    assert report.computed == N and report.reused == 0 and not report.failures
    assert list(report.keys) == list(ref_report.keys)  # ids in source order, same keys
    _assert_same_rows(store, report, ref_rows)
    # resumable: nothing left to do on a second run
    again = encode_sources(sources, store, client=client, progress=False)
    assert again.computed == 0 and again.reused == N

    basis = fit_spectral_basis_dask(client, store, list(report.keys.values()), block_columns=BLOCK,
                                    basis_out=tmp_path / "basis.npy", progress=False)
    assert isinstance(basis.basis, np.memmap) and not list(tmp_path.glob(".basis.npy.*.tmp"))
    np.testing.assert_allclose(basis.singular_values, ref_basis.singular_values, rtol=1e-10)
    np.testing.assert_allclose(basis.features, ref_basis.features, rtol=1e-8, atol=1e-8 * ref_basis.singular_values[0])
    np.testing.assert_allclose(basis.basis, ref_basis.basis, atol=1e-5)
    # and in memory (no basis file): the blocks come back to the client
    in_memory = fit_spectral_basis_dask(client, store, list(report.keys.values()), block_columns=BLOCK, progress=False)
    np.testing.assert_allclose(in_memory.basis, ref_basis.basis, atol=1e-5)


@pytest.mark.parametrize("mode", ["full", "alpha"])
def test_prepare_artifact_on_a_scheduler_address(client, reference, tmp_path, mode):
    """encoder.backend=dask encoder.scheduler=<address> builds the same artifact as backend=local, in either
    store_projected mode (alpha: the rows outside the basis are encoded and projected as Dask tasks)."""
    data = DataConfig(name="chairs", num_shapes=N, validation_fraction=0.1, test_fraction=0.1, select="random", select_n=3)
    local = SpectralArtifact.load(prepare_artifact(data, EncoderConfig(resolution=R, workers=0, pictures=False, store_projected=mode),
                                                   tmp_path / "a", progress=False))
    enc = EncoderConfig(resolution=R, backend="dask", scheduler=client.scheduler.address, pictures=False, store_projected=mode)
    on_dask = SpectralArtifact.load(prepare_artifact(data, enc, tmp_path / "b", progress=False))
    assert on_dask.ids == local.ids and all(on_dask.split_ids(s) == local.split_ids(s) for s in ("projected", "validation", "test"))
    assert local.num_rows("projected") == 1 and on_dask.meta["store_projected"] == mode
    np.testing.assert_allclose(on_dask.singular_values, local.singular_values, rtol=1e-10)
    np.testing.assert_allclose(on_dask.features, local.features, atol=1e-8 * local.singular_values[0])
    for s in ("projected", "validation", "test"):
        np.testing.assert_allclose(on_dask.rows(s)[0], local.rows(s)[0], atol=1e-6 * local.singular_values[0])
    np.testing.assert_allclose(on_dask.basis(), local.basis(), atol=1e-5)
    assert on_dask.meta["encoder"]["backend"] == "dask"
    if mode == "alpha":  # only the 3 fit rows are stored in full
        assert len(_row_files(CoefficientStore(on_dask.meta["store"], on_dask.meta["row_settings"]))) == 3


def test_alpha_on_dask_survives_a_killed_worker(client, reference, tmp_path):
    """encode_alpha on the cluster: a worker killed in the middle of a chunk is retried by the scheduler; every α
    lands once and equals the local path's."""
    from spodify.pipeline.prepare import encode_alpha

    sources, _, _, basis = reference
    V = tmp_path / "basis.npy"
    np.save(V, np.asarray(basis.basis, dtype=np.float32))
    flag = tmp_path / "crashed"
    store = store_for(EncoderConfig(resolution=R), tmp_path / "dask")
    report = encode_alpha(_crashing_sources(sources, 2, flag), store, V, client=client, progress=False)
    assert flag.exists() and not report.failures and report.encoded == N and len(report.keys) == N
    local_store = store_for(EncoderConfig(resolution=R), tmp_path / "local")
    local = encode_alpha(sources, local_store, V, workers=0, progress=False)
    assert list(local.keys.values()) == list(report.keys.values())
    for akey in report.keys.values():
        np.testing.assert_allclose(store.load_alpha(akey), local_store.load_alpha(akey), rtol=1e-12, atol=1e-12)
    assert len(list((store.root / "alpha").glob("*/*.npy"))) == N and not _row_files(store)
    client.wait_for_workers(2, timeout=60)


def test_unknown_backend_fails_fast():
    with pytest.raises(ValueError, match="encoder.backend='spark'"):
        LazyClient(EncoderConfig(backend="spark"))


def _crashing_sources(sources: list[ShapeSource], victim: int, flag: Path) -> list[ShapeSource]:
    s = sources[victim]
    crash = CrashOnceSource(id=s.id, path=s.path, family=s.family, index=s.index, seed=s.seed, flag=str(flag))
    return [crash if i == victim else x for i, x in enumerate(sources)]


def test_killed_worker_is_retried_without_lost_or_duplicate_rows(client, reference, tmp_path):
    """A worker dies inside a task: the scheduler reruns the task elsewhere; every row once."""
    sources, _, ref_rows, _ = reference
    flag = tmp_path / "crashed"
    store = store_for(EncoderConfig(resolution=R), tmp_path)
    report = encode_sources(_crashing_sources(sources, 2, flag), store, client=client, progress=False)
    assert flag.exists()  # the worker really died
    assert report.computed == N and not report.failures
    _assert_same_rows(store, report, ref_rows)
    client.wait_for_workers(2, timeout=60)


def test_killed_worker_beyond_retries_is_reported_and_a_rerun_completes(client, reference, tmp_path):
    """With no retries allowed the dead task is a per-mesh failure (not recorded in the store); a re-run completes."""
    sources, _, ref_rows, _ = reference
    old = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
    client.run_on_scheduler(lambda dask_scheduler: setattr(dask_scheduler, "allowed_failures", 0))
    try:
        flag = tmp_path / "crashed"
        store = store_for(EncoderConfig(resolution=R), tmp_path)
        crashing = _crashing_sources(sources, 4, flag)
        report = encode_sources(crashing, store, client=client, progress=False)
    finally:
        client.run_on_scheduler(lambda dask_scheduler: setattr(dask_scheduler, "allowed_failures", old))
    assert flag.exists()
    failed = {f["id"] for f in report.failures}
    assert sources[4].id in failed  # the victim (and any task queued on the dead worker)
    assert all("KilledWorker" in f["reason"] for f in report.failures)
    assert report.computed == N - len(failed) and len(_row_files(store)) == N - len(failed)
    assert not any(store.has(report_key) for report_key in (store.key(s.fingerprint()) for s in sources if s.id in failed))
    assert not list((store.root / "failures").glob("*.json"))  # transient: not remembered as a bad mesh
    client.wait_for_workers(2, timeout=60)

    rerun = encode_sources(crashing, store, client=client, progress=False)  # the flag exists: no crash now
    assert rerun.computed == len(failed) and rerun.reused == N - len(failed) and not rerun.failures
    _assert_same_rows(store, rerun, ref_rows)
    infos = [json.loads(p.with_suffix(".json").read_text()) for p in _row_files(store)]
    assert sorted(i["id"] for i in infos) == sorted(s.id for s in sources)


def test_worker_lost_after_writing_its_row_counts_as_encoded(client, reference, tmp_path):
    """KilledWorker for a task whose row is in the store: the store is the record, not the scheduler."""
    sources, _, ref_rows, _ = reference
    store = store_for(EncoderConfig(resolution=R), tmp_path)
    s = sources[1]
    victim = WriteThenCrashSource(id=s.id, family=s.family, index=s.index, seed=s.seed, flag=str(tmp_path / "crashed"),
                                  store_root=str(store.root))
    old = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
    client.run_on_scheduler(lambda dask_scheduler: setattr(dask_scheduler, "allowed_failures", 0))
    try:
        report = encode_sources([victim], store, client=client, progress=False)
    finally:
        client.run_on_scheduler(lambda dask_scheduler: setattr(dask_scheduler, "allowed_failures", old))
    assert (tmp_path / "crashed").exists()
    assert report.computed == 1 and not report.failures and list(report.keys) == [s.id]
    np.testing.assert_allclose(store.load(report.keys[s.id]), ref_rows[report.keys[s.id]], rtol=0, atol=1e-6)
    client.wait_for_workers(2, timeout=60)
