"""Shared caches: rows verified on read, artifacts hashed over every byte and checked on load, one
builder per artifact (two real processes), fsync before rename, ids that do not collide."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from spodify.config import DataConfig, EncoderConfig
from spodify.encoder.artifact import (
    ARTIFACT_FILES,
    ArtifactHashError,
    SpectralArtifact,
    artifact_content_hash,
    legacy_artifact_content_hash,
)
from spodify.encoder.store import CoefficientStore
from spodify.testing import make_synthetic_artifact

SETTINGS = {"resolution": 16, "limiter": "tanh"}


def _tiny_data() -> tuple[DataConfig, EncoderConfig]:
    return (DataConfig(name="chairs", family="chairs", num_shapes=8, validation_fraction=0.125, test_fraction=0.125),
            EncoderConfig(resolution=16, workers=0, pictures=False))


# ----------------------------------------------------------------------------- store rows


def test_a_truncated_or_altered_row_is_not_present(tmp_path):
    store = CoefficientStore(tmp_path / "s", SETTINGS)
    key = store.key("a")
    store.write(key, np.arange(64, dtype=np.float32), {"id": "a"})
    assert store.has(key) and store.row_problem(key) is None
    path = store.row_path(key)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated
    assert not store.has(key) and "bytes" in store.row_problem(key)
    flipped = bytearray(data)
    flipped[-3] ^= 0x01  # same size, one bit of one value changed
    path.write_bytes(bytes(flipped))
    assert not store.has(key) and "sha256" in store.row_problem(key)
    store.write(key, np.arange(64, dtype=np.float32), {"id": "a"})
    assert store.has(key)
    np.testing.assert_array_equal(store.load(key), np.arange(64, dtype=np.float32))


def test_a_row_from_before_checksums_is_checked_by_its_header(tmp_path):
    """Rows written without row_bytes/row_sha256 stay usable when whole, and are refused when truncated."""
    from spodify.io import atomic_save_npy, atomic_write_json

    store = CoefficientStore(tmp_path / "s", SETTINGS)
    key = store.key("old")
    atomic_write_json(store.info_path(key), {"id": "old"})
    atomic_save_npy(store.row_path(key), np.ones(50, dtype=np.float32))
    assert store.has(key)
    path = store.row_path(key)
    path.write_bytes(path.read_bytes()[:-8])
    assert not store.has(key)


def test_prepare_reencodes_a_truncated_row_instead_of_failing(tmp_path):
    """The issue's reproduction: one row truncated to half, the artifact deleted, the same build again."""
    import shutil

    from spodify.encoder.encode import store_for
    from spodify.pipeline.prepare import prepare_artifact

    data, enc = _tiny_data()
    first = SpectralArtifact.load(prepare_artifact(data, enc, tmp_path / "cache", progress=False))
    store = store_for(enc, (tmp_path / "cache").resolve())
    key = first.meta["row_keys"]["fit"][0]
    path = store.row_path(key)
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) // 2])
    shutil.rmtree(first.root)
    again = SpectralArtifact.load(prepare_artifact(data, enc, tmp_path / "cache", progress=False))
    assert path.read_bytes() == whole and store.has(key)  # re-encoded, the same bytes as before
    np.testing.assert_array_equal(again.features, first.features)


# ----------------------------------------------------------------------------- the artifact's content hash


@pytest.fixture()
def art(tmp_path):
    return make_synthetic_artifact(tmp_path / "a", n_fit=12, n_heldout=5, coeff_shape=(16, 16, 32))  # m = 8192 basis rows


@pytest.mark.parametrize("name", ARTIFACT_FILES)
def test_the_content_hash_covers_every_byte_of_every_file(art, name):
    """Change one byte at each of several places (four bytes 17 apart in the middle, spanning two
    neighbouring basis rows, and one near the end; in JSON an inner character): the hash must change
    every time. The old hash read every other basis row at m = 8192 and missed half of these."""
    path = art.root / name
    original = path.read_bytes()
    before = artifact_content_hash(art.root)
    positions = [len(original) // 2 + 1 + 17 * j for j in range(4)] + [len(original) - 2]
    for pos in positions:
        changed = bytearray(original)
        changed[pos] = (changed[pos] + 1) % 256 if name.endswith(".npy") else ord("x") if changed[pos] != ord("x") else ord("y")
        path.write_bytes(bytes(changed))
        assert artifact_content_hash(art.root) != before, f"{name} byte {pos} not covered"
        path.write_bytes(original)
    assert artifact_content_hash(art.root) == before


def test_the_hash_is_checked_on_load_and_names_the_directory(art):
    SpectralArtifact.load(art.root)  # as written: fine
    hf = art.root / "test_features.npy"
    data = bytearray(hf.read_bytes())
    data[-1] ^= 0xFF
    hf.write_bytes(bytes(data))
    with pytest.raises(ArtifactHashError, match=str(art.root)):
        SpectralArtifact.load(art.root)
    SpectralArtifact.load(art.root, verify=False)  # the opt-out reads it as it is


def test_an_artifact_hashed_the_old_way_still_loads(art):
    (art.root / "content_hash.txt").write_text(legacy_artifact_content_hash(art.root))
    assert SpectralArtifact.load(art.root).content_hash == legacy_artifact_content_hash(art.root)


def test_the_hash_is_chunked_and_matches_a_whole_file_reference(art, monkeypatch):
    """An independent reference (each file read whole) gives the same digest with 1 KiB chunks."""
    import hashlib

    import spodify.encoder.artifact as artifact_mod

    h = hashlib.sha256()
    for name in ARTIFACT_FILES:
        data = (art.root / name).read_bytes()
        h.update(f"{name}\0{len(data)}\0".encode() + data)
    monkeypatch.setattr(artifact_mod, "HASH_CHUNK_BYTES", 1024)
    assert artifact_content_hash(art.root) == h.hexdigest()[:16]


# ----------------------------------------------------------------------------- atomic writes


def test_atomic_writes_fsync_the_file_before_the_rename(tmp_path, monkeypatch):
    import spodify.io as io

    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(io.os, "fsync", lambda fd: events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))) or real_fsync(fd))
    monkeypatch.setattr(io.os, "replace", lambda a, b: events.append(("replace", str(a))) or real_replace(a, b))
    io.atomic_save_npy(tmp_path / "x.npy", np.ones(3))
    kinds = [k for k, _ in events]
    tmp = events[kinds.index("replace")][1]
    assert ("fsync", tmp) in events[: kinds.index("replace")]  # the data reached the disk first
    assert ("fsync", str(tmp_path)) in events[kinds.index("replace"):]  # then the directory entry


def test_generate_writes_alpha_through_the_atomic_writer(tmp_path, monkeypatch):
    """pipeline/generate.py names spodify.io's writer for alpha.npy, never a bare np.save into the output folder."""
    import ast

    import spodify.pipeline.generate as gen

    tree = ast.parse(Path(gen.__file__).read_text())
    bare = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
            and n.func.attr in ("save", "savez", "savez_compressed") and getattr(n.func.value, "id", None) == "np"]
    assert bare == [], f"np.save at lines {bare} of {gen.__file__}"
    assert sum(1 for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == "atomic_save_npy") >= 2


# ----------------------------------------------------------------------------- two builders at once

_BUILDER = textwrap.dedent("""
    import logging, sys, time
    from pathlib import Path
    from spodify.config import DataConfig, EncoderConfig
    from spodify.pipeline.prepare import prepare_artifact
    logging.basicConfig(level=logging.INFO, stream=sys.stdout, format="%(name)s %(message)s")
    data = DataConfig(name="chairs", family="chairs", num_shapes=8, validation_fraction=0.125, test_fraction=0.125)
    enc = EncoderConfig(resolution=16, workers=0, pictures=False)
    Path(sys.argv[2]).touch()  # ready
    while not Path(sys.argv[3]).exists():  # both start building at the same moment
        time.sleep(0.01)
    print("DIR", prepare_artifact(data, enc, sys.argv[1], progress=False))
""")


@pytest.mark.slow
def test_two_processes_building_one_artifact_leave_one_consistent_artifact(tmp_path):
    """Two builders released at once on a store that already holds the rows (so both reach the artifact
    within milliseconds): exactly one builds, the other waits for it and reuses its artifact."""
    import shutil
    import time

    from spodify.pipeline.prepare import prepare_artifact

    cache = tmp_path / "cache"
    data, enc = _tiny_data()
    shutil.rmtree(prepare_artifact(data, enc, cache, progress=False))  # the rows stay in the store
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    go = tmp_path / "go"
    ready = [tmp_path / f"ready{i}" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-c", _BUILDER, str(cache), str(r), str(go)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for r in ready]
    deadline = time.monotonic() + 120
    while not all(r.exists() for r in ready):
        assert time.monotonic() < deadline and all(p.poll() is None for p in procs), "a builder did not start"
        time.sleep(0.02)
    go.touch()
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), "\n".join(o[-3000:] for o in outs)
    dirs = {line.split(" ", 1)[1] for o in outs for line in o.splitlines() if line.startswith("DIR ")}
    assert len(dirs) == 1
    built = sum(": built" in o for o in outs)
    reused = sum("reused" in o for o in outs)
    assert (built, reused) == (1, 1), outs
    root = Path(dirs.pop())
    art = SpectralArtifact.load(root)  # verifies every byte against content_hash.txt
    assert art.content_hash == artifact_content_hash(root)
    assert json.loads((root / "ids.json").read_text())["fit"] == art.ids
    assert [p.name for p in (cache / "artifacts").iterdir() if not p.name.startswith(".")] == [root.name]


# ----------------------------------------------------------------------------- ids of reconstruct inputs


def test_inputs_with_the_same_stem_get_different_ids(tmp_path):
    from spodify.pipeline.reconstruct import _input_sources, input_ids

    files = [str(tmp_path / "a" / "x.obj"), str(tmp_path / "b" / "x.obj"), str(tmp_path / "c" / "y.obj")]
    ids = [s.id for s in _input_sources(",".join(files))]
    assert len(set(ids)) == 3 and ids[2] == "y" and ids[0].endswith("a_x") and ids[1].endswith("b_x")
    assert len(set(input_ids(["a/x.obj", "a/x.obj"]))) == 2
