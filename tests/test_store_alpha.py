"""encoder.store_projected=alpha: the rows outside the basis are stored as α = C V only.

One data set (60 procedural chairs at R = 32; 6 validation, 6 test, 48 training candidates of which
20 fit the basis at random) is built in both modes, each in its own cache. The α mode must give the
artifact of the full mode (same splits, same basis, α within round-off, the same α served to
training), keep n full rows and N − n α files on disk (byte counts), re-encode after a refit exactly
the rows whose full row it does not have, and resume a killed build.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from spodify.config import DataConfig, EncoderConfig
from spodify.data.sources import list_sources
from spodify.encoder.artifact import SPLITS, SpectralArtifact
from spodify.encoder.basis import project
from spodify.encoder.encode import encode_mesh, encoder_settings, store_for
from spodify.encoder.store import CoefficientStore
from spodify.encoder.wavelet import lowpass_shape
from spodify.pipeline import prepare
from spodify.pipeline.prepare import prepare_artifact

R = 32
N = 60
N_FIT = 20
DATA = DataConfig(
    name="chairs",
    family="chairs",
    num_shapes=N,
    select="random",
    select_n=N_FIT,
    validation_fraction=0.1,
    test_fraction=0.1,
)
ALPHA = EncoderConfig(resolution=R, workers=2, pictures=False, store_projected="alpha")
FULL = replace(ALPHA, store_projected="full")
M = int(np.prod(lowpass_shape(R, "coif1", "symmetric")))  # 18³
NPY_HEADER = 128  # np.save's header (version 1.0, padded to 64 bytes) for a 1-D float array


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("alpha-store")
    alpha = SpectralArtifact.load(prepare_artifact(DATA, ALPHA, root / "alpha", progress=False))
    full = SpectralArtifact.load(prepare_artifact(DATA, FULL, root / "full", progress=False))
    return root, alpha, full


def _store(art: SpectralArtifact) -> CoefficientStore:
    return CoefficientStore(art.meta["store"], art.meta["row_settings"])


def test_alpha_mode_builds_the_full_mode_artifact(built):
    _, alpha, full = built
    assert alpha.root != full.root  # the mode is in the artifact key
    for split in SPLITS:
        assert alpha.split_ids(split) == full.split_ids(split)
    assert [alpha.num_rows(s) for s in SPLITS] == [N_FIT, N - N_FIT - 12, 6, 6]
    np.testing.assert_array_equal(np.asarray(alpha.basis()), np.asarray(full.basis()))  # same rows, same SVD: same bits
    np.testing.assert_array_equal(alpha.features, full.features)
    scale = np.abs(full.features).max()
    for split in SPLITS[1:]:
        a, f = alpha.rows(split)[0], full.rows(split)[0]
        # α projected in chunks in the encode workers vs _project_rows over the stored rows: float64 round-off only
        assert np.abs(a - f).max() <= 1e-12 * scale, split
    assert alpha.meta["store_projected"] == "alpha" and full.meta["store_projected"] == "full"
    assert alpha.meta["basis_sha256"] == prepare.basis_digest(alpha.root / "basis.npy")
    storage = alpha.meta["storage"]
    assert storage["num_full_rows"] == N_FIT and storage["num_alpha_rows"] == N - N_FIT
    assert storage["array_bytes"] == N_FIT * 4 * M + (N - N_FIT) * 8 * alpha.rank


def test_stored_alpha_is_the_projection_of_the_full_row(built):
    """Each α file against α = C V of the same shape's row, encoded again here (float64 product)."""
    _, alpha, full = built
    store, settings = _store(alpha), alpha.meta["row_settings"]
    V = np.asarray(alpha.basis(), dtype=np.float64)
    by_id = {s.id: s for s in list_sources(DATA)}
    for split in SPLITS[1:]:
        ids, keys = alpha.split_ids(split), alpha.meta["alpha_keys"][split]
        stored = np.stack([store.load_alpha(k) for k in keys])
        np.testing.assert_array_equal(stored, alpha.rows(split)[0])  # the artifact serves the stored α
        for i in ids[:3]:
            row = encode_mesh(by_id[i].load(), settings)[0].astype(np.float64)
            want = row @ V
            got = stored[ids.index(i)]
            assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
            info = store.alpha_info(keys[ids.index(i)])
            assert info["basis_sha256"] == alpha.meta["basis_sha256"] and info["sq_norm"] == pytest.approx(
                row @ row, rel=1e-12
            )
    # the held-out error of the diagnostics reads ‖C‖² from the α records: the full mode's numbers
    a = (alpha.root / "reconstruction_error.csv").read_text()
    f = (full.root / "reconstruction_error.csv").read_text()
    assert a.splitlines()[0] == f.splitlines()[0]
    for la, lf in zip(a.splitlines()[1:], f.splitlines()[1:]):
        np.testing.assert_allclose([float(x) for x in la.split(",")], [float(x) for x in lf.split(",")], rtol=1e-5)


def test_disk_is_n_full_rows_plus_alpha_files(built):
    _, alpha, full = built
    r = alpha.rank
    a, f = _store(alpha).disk_usage(), _store(full).disk_usage()
    assert a["rows"] == {**a["rows"], "files": N_FIT, "npy_bytes": N_FIT * (NPY_HEADER + 4 * M)}
    assert a["alpha"] == {**a["alpha"], "files": N - N_FIT, "npy_bytes": (N - N_FIT) * (NPY_HEADER + 8 * r)}
    assert f["rows"]["files"] == N and f["rows"]["npy_bytes"] == N * (NPY_HEADER + 4 * M) and f["alpha"]["files"] == 0
    for p in _store(alpha).alpha_path("x").parents[1].glob("*/*.npy"):
        assert p.stat().st_size == NPY_HEADER + 8 * r
    # every file of the α store (rows, α, their records, settings, failures): a quarter of the full store's
    total = sum(p.stat().st_size for p in _store(alpha).root.rglob("*") if p.is_file() and "selection" not in p.parts)
    total_full = sum(p.stat().st_size for p in _store(full).root.rglob("*") if p.is_file())
    assert total < 0.45 * total_full, (total, total_full)


def test_alpha_and_full_artifacts_train_on_the_same_alpha(built):
    from spodify.training.datamodule import SpectralDataModule

    _, alpha, full = built
    for rows in ("fit", "all"):
        dms = [
            SpectralDataModule(
                d=16, batch_size=8, artifact_dir=a.root, on_device=False, train_rows=rows, progress=False
            )
            for a in (alpha, full)
        ]
        for dm in dms:
            dm.setup("fit")
        assert dms[0].train_alpha.shape == (N_FIT if rows == "fit" else N - 12, 16)
        np.testing.assert_allclose(dms[0].train_alpha.numpy(), dms[1].train_alpha.numpy(), rtol=0, atol=1e-6)
        np.testing.assert_allclose(dms[0].val_alpha.numpy(), dms[1].val_alpha.numpy(), rtol=0, atol=1e-6)
        assert dms[0].sigma_data == pytest.approx(dms[1].sigma_data, rel=1e-7)


def _count_encodes(monkeypatch) -> list[str]:
    calls: list[str] = []
    real = prepare.encode_mesh

    def counting(mesh, settings):
        calls.append("x")
        return real(mesh, settings)

    monkeypatch.setattr(prepare, "encode_mesh", counting)
    return calls


def test_refit_with_another_n_reencodes_exactly_the_rows_it_must(built, tmp_path, monkeypatch, capsys):
    root, first, _ = built
    shutil.copytree(root / "alpha", tmp_path / "cache")
    enc = replace(ALPHA, workers=0)  # in this process: the encodes can be counted
    calls = _count_encodes(monkeypatch)
    capsys.readouterr()
    second = SpectralArtifact.load(
        prepare_artifact(replace(DATA, select_n=25), enc, tmp_path / "cache", progress=False)
    )
    out = capsys.readouterr().out
    f1, f2 = set(first.ids), set(second.ids)
    everyone = {i for s in SPLITS for i in first.split_ids(s)}
    outside2 = everyone - f2
    assert len(f2) == 25 and f1 != f2 and second.meta["basis_sha256"] != first.meta["basis_sha256"]
    # encoded: the new fit rows (stored as α only) in full, and every row outside the new basis that has no full row
    assert len(calls) == len(f2 - f1) + len(outside2 - f1)
    report = json.loads((second.root / "report.json").read_text())
    assert report["fit_rows"] == {"computed": len(f2 - f1), "reused": len(f2 & f1), "were_alpha_only": len(f2 - f1)}
    a = report["alpha_rows"]
    assert (a["reused"], a["projected_from_full_rows"], a["encoded"], a["reencoded_basis_changed"]) == (
        0,
        len(outside2 & f1),
        0,
        len(outside2 - f1),
    )
    assert a["other_bases"] == [first.meta["basis_sha256"][:16]]
    assert f"basis changed: {len(outside2 - f1)} rows outside the basis must be re-encoded" in out
    assert f"fit set changed: {len(f2 - f1)} fit rows must be encoded in full" in out
    usage = CoefficientStore(second.meta["store"], second.meta["row_settings"]).disk_usage()
    assert usage["rows"]["files"] == len(f1 | f2) and usage["alpha"]["files"] == (N - N_FIT) + len(outside2)
    # the old α never serve the new basis: the new ones equal a projection onto it
    store = CoefficientStore(second.meta["store"], second.meta["row_settings"])
    full_store = store_for(FULL, root / "full")
    keys = second.meta["row_keys"]["test"]
    want = project(np.stack([full_store.load(k) for k in keys]), second.basis())
    np.testing.assert_allclose(second.rows("test")[0], want, rtol=0, atol=1e-12 * np.abs(want).max())
    assert all(k.endswith(second.meta["basis_sha256"][:16]) for k in second.meta["alpha_keys"]["test"])
    assert store.has_alpha(store.alpha_key(keys[0], first.meta["basis_sha256"]))  # the old α stay (another artifact's)

    # the same artifact built again (its directory deleted): the same basis, every α reused, nothing encoded
    shutil.rmtree(second.root)
    del calls[:]
    again = SpectralArtifact.load(prepare_artifact(replace(DATA, select_n=25), enc, tmp_path / "cache", progress=False))
    assert calls == [] and again.meta["basis_sha256"] == second.meta["basis_sha256"]
    assert json.loads((again.root / "report.json").read_text())["alpha_rows"]["reused"] == N - 25
    np.testing.assert_array_equal(again.rows("projected")[0], second.rows("projected")[0])


_BUILD = """
import sys
from spodify.config import DataConfig, EncoderConfig
from spodify.pipeline.prepare import prepare_artifact
data = DataConfig(name="chairs", family="chairs", num_shapes={n}, select="random", select_n={n_fit},
                  validation_fraction=0.1, test_fraction=0.1)
prepare_artifact(data, EncoderConfig(resolution={R}, workers=0, pictures=False, store_projected="alpha"), sys.argv[1],
                 progress=False)
"""


def test_killed_alpha_build_resumes_where_it_stopped(tmp_path, monkeypatch):
    n, n_fit = 30, 10
    data = replace(DATA, num_shapes=n, select_n=n_fit)
    enc = replace(ALPHA, workers=0)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", _BUILD.format(n=n, n_fit=n_fit, R=R), str(killed)])
    deadline = time.time() + 180

    def alpha_done() -> int:  # whole α files only (a writer's temporary starts with '.')
        return sum(not p.name.startswith(".") for p in killed.glob("stores/*/alpha/*/*.npy"))

    while time.time() < deadline and alpha_done() < 1 and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = alpha_done()
    assert 1 <= partial < n - n_fit, "the build finished before it could be interrupted"
    assert not list(killed.glob("artifacts/*/content_hash.txt"))  # no artifact yet
    alpha_dir = next(killed.glob("stores/*/alpha/*/*.npy")).parent
    (alpha_dir / ".0123.npy.killed.npy").write_bytes(b"\x93NUMPY")  # what a kill mid-write leaves
    (alpha_dir / ".0123.json.killed.tmp").write_text("{")

    calls = _count_encodes(monkeypatch)
    resumed = SpectralArtifact.load(prepare_artifact(data, enc, killed, progress=False))
    report = json.loads((resumed.root / "report.json").read_text())
    assert report["basis_reused_from_interrupted_build"] is True  # the killed build's basis: its α stay valid
    assert report["fit_rows"]["reused"] == n_fit and report["alpha_rows"]["reused"] == partial
    assert report["alpha_rows"]["encoded"] == n - n_fit - partial and len(calls) == n - n_fit - partial
    assert not list(killed.glob("stores/*/alpha/*/.*"))  # the temporaries are swept

    clean = SpectralArtifact.load(prepare_artifact(data, enc, tmp_path / "clean", progress=False))
    for split in SPLITS:
        assert resumed.split_ids(split) == clean.split_ids(split)
    np.testing.assert_allclose(resumed.singular_values, clean.singular_values, rtol=1e-10)
    scale = np.abs(clean.features).max()
    for split in SPLITS[1:]:
        np.testing.assert_allclose(resumed.rows(split)[0], clean.rows(split)[0], rtol=0, atol=1e-6 * scale)


def test_alpha_mode_projects_existing_full_rows_instead_of_encoding(built, tmp_path, monkeypatch):
    """Switching a full-mode cache to alpha: every row is in the store, so nothing is encoded."""
    root, alpha, _ = built
    shutil.copytree(root / "full", tmp_path / "cache")
    calls = _count_encodes(monkeypatch)
    art = SpectralArtifact.load(prepare_artifact(DATA, replace(ALPHA, workers=0), tmp_path / "cache", progress=False))
    assert calls == []
    assert json.loads((art.root / "report.json").read_text())["alpha_rows"]["projected_from_full_rows"] == N - N_FIT
    for split in SPLITS[1:]:
        np.testing.assert_allclose(
            art.rows(split)[0], alpha.rows(split)[0], rtol=0, atol=1e-12 * np.abs(alpha.features).max()
        )


def test_bad_meshes_and_cluster_selection_in_alpha_mode(tmp_path):
    """A folder with unreadable files, select=cluster: the selection samples clouds before anything is
    encoded, leaves the bad files out, and the artifact lists them; the fit rows are the only full rows."""
    import trimesh

    from spodify.data.procedural import generate_shape

    folder = tmp_path / "meshes"
    folder.mkdir()
    for i in range(5):
        generate_shape("chairs", i, 0).export(folder / f"chair_{i}.obj")
        trimesh.creation.torus(0.5, 0.12 + 0.02 * i, major_sections=24, minor_sections=12).export(
            folder / f"torus_{i}.obj"
        )
    (folder / "empty.obj").write_text("")
    (folder / "nan.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\nnan 1 0\n3 0 1 2\n")
    data = DataConfig(
        name="mixed",
        source="folder",
        root=str(folder),
        select="cluster",
        select_n=2,
        select_points=256,
        validation_fraction=0.0,
        test_fraction=0.25,
        seed=0,
    )
    enc = EncoderConfig(resolution=16, workers=0, pictures=False)  # the default: alpha
    art = SpectralArtifact.load(prepare_artifact(data, enc, tmp_path / "cache", progress=False))
    meta = art.meta
    assert meta["store_projected"] == "alpha" and len(art.ids) == 2
    assert sorted(i.split("_")[0] for i in art.ids) == ["chair", "torus"]  # one representative per family
    assert sorted(f["source"].rsplit("/", 1)[-1] for f in meta["failures"]) == ["empty.obj", "nan.off"]
    assert sum(meta[f"num_{s}"] for s in SPLITS) == 10
    usage = CoefficientStore(meta["store"], meta["row_settings"]).disk_usage()
    assert usage["rows"]["files"] == 2 and usage["alpha"]["files"] == 8


def test_store_projected_is_validated():
    from spodify.validation import ConfigError, validate_config

    with pytest.raises(ConfigError, match="encoder.store_projected='alphaa'"):
        validate_config({"encoder": {"store_projected": "alphaa"}}, "train")
    with pytest.raises(ValueError, match="store_projected"):
        prepare.store_mode(EncoderConfig(store_projected="rows"))
    assert prepare.store_mode(EncoderConfig()) == "alpha"
    assert prepare.store_mode({"resolution": 64}) == "full"  # a config written before the key: what it was built with
    assert encoder_settings(ALPHA) == encoder_settings(FULL)  # one store for both modes
