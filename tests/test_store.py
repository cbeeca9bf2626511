"""The coefficient store: atomic rows (a killed writer leaves nothing that reads as valid), keys, settings."""

from __future__ import annotations

import json

import numpy as np
import pytest

import spodify.encoder.store as store_mod
from spodify.encoder.store import CoefficientStore
from spodify.io import atomic_save_npy, atomic_write_json

SETTINGS = {"resolution": 16, "limiter": "tanh"}


def _killed_save(real_save):
    """np.save that writes the header and part of the data, then dies (a killed process)."""

    def save(file, arr, *a, **kw):
        real_save(file, arr[: max(1, arr.size // 3)], *a, **kw)
        raise KeyboardInterrupt("killed while writing")

    return save


def test_row_write_killed_midway_leaves_no_row(tmp_path, monkeypatch):
    store = CoefficientStore(tmp_path / "s", SETTINGS)
    key = store.key("fingerprint-a")
    monkeypatch.setattr(store_mod.np, "save", _killed_save(np.save))
    with pytest.raises(KeyboardInterrupt):
        store.write(key, np.arange(30, dtype=np.float32), {"id": "a"})
    monkeypatch.undo()
    assert not store.has(key)  # a half-written row must not read as valid
    assert not store.row_path(key).exists()
    leftovers = [p.name for p in store.row_path(key).parent.iterdir()]
    assert all(not name.endswith(".npy") or name.startswith(".") for name in leftovers)
    assert not any(p.suffix == ".npy" and not p.name.startswith(".") for p in store.row_path(key).parent.iterdir())
    # the rerun writes it whole
    store.write(key, np.arange(30, dtype=np.float32), {"id": "a"})
    np.testing.assert_array_equal(store.load(key), np.arange(30, dtype=np.float32))
    assert [p.name for p in store.row_path(key).parent.iterdir() if p.name.startswith(".")] == []


def test_atomic_helpers_replace_whole_files(tmp_path, monkeypatch):
    path = tmp_path / "x.npy"
    atomic_save_npy(path, np.ones(4))
    monkeypatch.setattr(store_mod.np, "save", _killed_save(np.save))
    with pytest.raises(KeyboardInterrupt):
        atomic_save_npy(path, np.zeros(100))
    monkeypatch.undo()
    np.testing.assert_array_equal(np.load(path), np.ones(4))  # the old file survives intact
    atomic_write_json(tmp_path / "a.json", {"b": 1})
    assert json.loads((tmp_path / "a.json").read_text()) == {"b": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "x.npy"]  # no temporaries left


def test_atomic_writes_honour_the_umask_like_open(tmp_path):
    """Files written through a temporary (mkstemp: 0600) get the mode a plain open() would give."""
    import os
    import stat

    old = os.umask(0o022)
    try:
        atomic_write_json(tmp_path / "a.json", {"b": 1})
        (tmp_path / "plain.txt").write_text("x")
        assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == stat.S_IMODE((tmp_path / "plain.txt").stat().st_mode) == 0o644
        os.umask(0o077)
        atomic_save_npy(tmp_path / "x.npy", np.ones(2))
        assert stat.S_IMODE((tmp_path / "x.npy").stat().st_mode) == 0o600
    finally:
        os.umask(old)


def test_row_round_trip_info_and_failures(tmp_path):
    store = CoefficientStore(tmp_path / "s", SETTINGS)
    key = store.key("fp")
    store.write_failure(key, {"id": "a", "reason": "open sheet"})
    assert store.failure(key)["reason"] == "open sheet"
    store.write(key, np.array([[1.0, 2.0], [3.0, 4.0]]), {"id": "a", "seconds": 0.5})
    assert store.failure(key) is None  # a success clears the old failure
    np.testing.assert_array_equal(store.load(key), [1, 2, 3, 4])
    assert store.load(key).dtype == np.float32 and store.info(key)["seconds"] == 0.5
    X = store.matrix([key, key])
    np.testing.assert_array_equal(X.columns(1, 3), [[2, 3], [2, 3]])
    np.testing.assert_allclose(X.squared_norms(), [30.0, 30.0])


def test_keys_depend_on_settings_and_fingerprint_and_settings_are_pinned(tmp_path):
    a = CoefficientStore(tmp_path / "a", SETTINGS)
    b = CoefficientStore(tmp_path / "b", {**SETTINGS, "resolution": 32})
    assert a.key("x") != a.key("y") and a.key("x") != b.key("x") and a.key("x") == CoefficientStore(tmp_path / "a", SETTINGS).key("x")
    with pytest.raises(ValueError, match="other encoder settings"):
        CoefficientStore(tmp_path / "a", {**SETTINGS, "limiter": "clip"})
    with pytest.raises(ValueError, match="no rows"):
        a.matrix([])
