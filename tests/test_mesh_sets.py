"""Mesh sets read on demand (spodify.pipeline.mesh_sets) and the one-pass scoring of evaluate_sets:
the same numbers as the lists they replace, with at most one chunk of meshes alive."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
import trimesh

from spodify.config import EvaluateConfig
from spodify.encoder.decode import decode_features
from spodify.metrics import mesh_quality, usable_pointclouds
from spodify.pipeline.evaluate import evaluate_sets, quality_and_clouds
from spodify.pipeline.mesh_sets import LazyMeshes, decoded_meshes, mesh_files
from spodify.testing import make_synthetic_artifact


def _shapes(n: int) -> list[trimesh.Trimesh | None]:
    """Closed boxes and spheres, a two-part mesh, an open one and an empty slot: every quality case."""
    out: list[trimesh.Trimesh | None] = []
    for i in range(n):
        kind = i % 5
        if kind == 0:
            out.append(trimesh.creation.icosphere(subdivisions=2, radius=0.3 + 0.01 * i))
        elif kind == 1:
            out.append(trimesh.creation.box(extents=(0.5, 0.2 + 0.01 * i, 0.3)))
        elif kind == 2:
            a = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
            b = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
            b.apply_translation((0.6, 0, 0))
            out.append(trimesh.util.concatenate([a, b]))
        elif kind == 3:
            box = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
            out.append(trimesh.Trimesh(box.vertices, box.faces[2:], process=False))  # a hole
        else:
            out.append(None)
    return out


class Tracked:
    """A lazy set of `_shapes` that records how many meshes it made are still alive at each make."""

    def __init__(self, n: int, chunk: int):
        self.source = _shapes(n)
        self.refs: list[weakref.ref] = []
        self.most_alive = 0
        self.calls: list[tuple[int, int]] = []
        self.set = LazyMeshes(n, self.make, chunk=chunk)

    def make(self, a: int, b: int) -> list:
        gc.collect()
        self.most_alive = max(self.most_alive, sum(r() is not None for r in self.refs))
        self.calls.append((a, b))
        made = [None if m is None else m.copy() for m in self.source[a:b]]
        self.refs += [weakref.ref(m) for m in made if m is not None]
        return made


def test_lazy_meshes_index_slice_iterate_and_concat():
    t = Tracked(11, chunk=4)
    s = t.set
    assert len(s) == 11 and s[4] is None and s[-1] is not None
    assert np.allclose(s[0].vertices, t.source[0].vertices)
    assert [m is None for m in s[2:7]] == [m is None for m in t.source[2:7]]
    assert len(s[::3]) == 4 and len(s[5:5]) == 0
    with pytest.raises(IndexError):
        s[11]
    t.calls.clear()
    assert len(list(s)) == 11
    assert t.calls == [(0, 4), (4, 8), (8, 11)]  # chunk by chunk
    both = LazyMeshes.concat([s, Tracked(3, chunk=2).set])
    assert len(both) == 14
    got = both[9:13]
    assert [m is None for m in got] == [m is None for m in (t.source[9:] + _shapes(3)[:2])]
    assert sum(1 for _ in both) == 14
    with pytest.raises(RuntimeError, match="made 1 meshes for rows 0..1"):
        LazyMeshes(3, lambda a, b: [None], chunk=2)[0:2]


def test_one_pass_gives_the_numbers_of_the_two_list_passes():
    meshes = _shapes(12)
    cfg = EvaluateConfig(n_points=256, progress=False)
    t = Tracked(12, chunk=3)
    quality, pc, keep = quality_and_clouds(t.set, cfg, seed=7, desc="")
    want_q = mesh_quality(meshes)
    want_pc, want_keep = usable_pointclouds(meshes, 256, 7, cfg.normalization)
    assert quality == want_q
    assert keep == want_keep and np.array_equal(pc, want_pc)
    assert len(t.calls) == 4  # each mesh made once


def test_evaluate_sets_holds_one_chunk_of_a_lazy_set(tmp_path):
    """The 256³ evaluation was OOM-killed holding 500 decoded meshes: scoring a lazy set must keep at
    most one chunk alive (the old `mesh_quality(list(samples))` held every mesh: this fails on it)."""
    refs = [m for m in _shapes(10) if m is not None]
    cfg = EvaluateConfig(n_points=128, progress=False, cache_dir=str(tmp_path / "cache"))
    t = Tracked(15, chunk=2)
    res = evaluate_sets(t.set, refs, tmp_path / "out", cfg=cfg)
    whole = evaluate_sets(_shapes(15), refs, tmp_path / "out_list", cfg=cfg)
    assert t.most_alive <= 2, f"{t.most_alive} meshes of the lazy set were alive at once"
    for k in ("mmd_cd", "cov_cd", "nna_cd", "jsd", "single_component", "watertight", "with_floaters", "n_empty"):
        assert res[k] == whole[k], k


def test_mesh_files_reads_saved_samples(tmp_path):
    meshes = _shapes(6)
    names = []
    for i, m in enumerate(meshes):
        if m is None:
            names.append(None)
            continue
        m.export(tmp_path / f"s{i}.ply")
        names.append(f"s{i}.ply")
    s = mesh_files(tmp_path, names)
    for got, want in zip(s, meshes):
        assert (got is None) == (want is None)
        if want is not None:
            assert np.allclose(got.vertices, want.vertices, atol=1e-6) and len(got.faces) == len(want.faces)


def test_decoded_meshes_are_decode_features_meshes(tmp_path):
    art = make_synthetic_artifact(tmp_path / "art", n_fit=12, n_heldout=2, basis="shapes", resolution=24)
    alpha = art.features[:7, :8]
    want = decode_features(alpha, art, progress=False, batch_size=3)
    lazy = decoded_meshes(alpha, art, batch_size=3)
    got = list(lazy)
    assert len(got) == 7
    for g, w in zip(got, want):
        assert (g is None) == (w is None)
        if w is not None:
            assert np.array_equal(g.vertices, w.vertices) and np.array_equal(g.faces, w.faces)
    one = lazy[5]  # one row alone (a picture): the same surface up to the GEMM's rounding
    assert want[5] is not None and len(one.faces) > 0 and abs(one.area - want[5].area) < 1e-3 * want[5].area


def test_decoded_sets_share_one_decoder(tmp_path):
    """The oracle's and the Gaussian's sets decode through one V_d copy (4.3 GB at 256³, d = 512), not one each."""
    from spodify.pipeline.mesh_sets import shared_decoder

    art = make_synthetic_artifact(tmp_path / "art", n_fit=12, n_heldout=2, basis="shapes", resolution=24)
    a, b = decoded_meshes(art.features[:2, :8], art), decoded_meshes(art.features[2:4, :8], art)
    list(a), list(b)
    first = shared_decoder(art, 8)
    assert shared_decoder(art, 8) is first
    list(decoded_meshes(art.features[:2, :6], art))  # another d: the d = 8 copy is let go
    assert shared_decoder(art, 6) is not first and shared_decoder(art, 8) is not first
