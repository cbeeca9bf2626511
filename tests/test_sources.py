"""Shape sources: fingerprints follow the content (a changed file is re-encoded, an unchanged one reused)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from spodify.config import DataConfig
from spodify.data.sources import ShapeSource, folder_sources, list_sources, procedural_sources
from spodify.encoder.store import CoefficientStore
from spodify.pipeline.prepare import encode_sources

SETTINGS = {"resolution": 12, "pad": 0.05, "limiter": "tanh", "tanh_scale": 1.0, "clip_value": 0.1,
            "wavelet": "coif1", "wavelet_mode": "symmetric", "version": 0}


def _box(path, extents):
    trimesh.creation.box(extents=extents).export(path)
    return path


def test_fingerprint_follows_the_file_bytes(tmp_path):
    p = _box(tmp_path / "a.obj", (1.0, 0.5, 0.25))
    s = ShapeSource(id="a", path=str(p))
    before = s.fingerprint()
    assert before == ShapeSource(id="other-id", path=str(p)).fingerprint()  # content, not the name
    text = p.read_text()
    p.write_text(text.replace("0.5", "0.4", 1))  # same length, different bytes
    assert len(p.read_text()) == len(text)
    assert s.fingerprint() != before
    p.write_text(text)
    assert s.fingerprint() == before


def test_procedural_fingerprint_follows_the_parameters():
    a, b = procedural_sources("chairs", 2, seed=0)
    assert a.fingerprint() != b.fingerprint()
    assert a.fingerprint() == procedural_sources("chairs", 1, seed=0)[0].fingerprint()
    assert a.fingerprint() != procedural_sources("chairs", 1, seed=1)[0].fingerprint()


def test_changed_file_is_reencoded_not_reused(tmp_path):
    folder = tmp_path / "meshes"
    folder.mkdir()
    _box(folder / "a.obj", (0.8, 0.5, 0.3))
    _box(folder / "b.obj", (0.3, 0.3, 0.9))
    store = CoefficientStore(tmp_path / "store", SETTINGS)
    first = encode_sources(folder_sources(str(folder)), store, workers=0, progress=False)
    assert first.computed == 2 and first.reused == 0
    row_a = np.array(store.load(first.keys["a"]))
    _box(folder / "a.obj", (0.8, 0.2, 0.3))  # the file changes under the same name
    second = encode_sources(folder_sources(str(folder)), store, workers=0, progress=False)
    assert second.computed == 1 and second.reused == 1
    assert second.keys["a"] != first.keys["a"] and second.keys["b"] == first.keys["b"]
    assert not np.allclose(store.load(second.keys["a"]), row_a)  # the new row is the new shape's


def test_glb_files_are_listed_and_load(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 2.0, 0.5))
    box.export(tmp_path / "box.glb")
    (src,) = folder_sources(str(tmp_path))
    mesh = src.load()
    assert src.id == "box" and mesh.is_watertight
    assert mesh.volume == pytest.approx(1.0, rel=1e-6)
    np.testing.assert_allclose(np.sort(mesh.extents), [0.5, 1.0, 2.0], rtol=1e-6)


def test_list_sources_caps_and_rejects_unknown_source(tmp_path):
    assert len(list_sources(DataConfig(num_shapes=5, max_shapes=3))) == 3
    with pytest.raises(ValueError, match="unknown data.source 'foldr'"):
        list_sources(DataConfig(source="foldr"))
