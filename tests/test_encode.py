"""The encoder on real inputs: bad meshes, resumable stores, mesh layouts, signs on CGAL meshes."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from spodify.config import DataConfig, EncoderConfig
from spodify.data.meshio import MeshError, load_mesh
from spodify.data.sources import ShapeSource, list_sources
from spodify.encoder.decode import decode_coefficients
from spodify.encoder.encode import encode_mesh, encoder_settings, store_for
from spodify.encoder.normalize import normalization_transform
from spodify.encoder.sdf import grid_points, sdf_grid, winding_number
from spodify.encoder.store import CoefficientStore
from spodify.encoder.wavelet import lowpass_shape
from spodify.pipeline.prepare import encode_sources, prepare_artifact

R = 32


def _write(path: Path, text: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


@pytest.fixture
def bad_folder(tmp_path):
    root = tmp_path / "meshes"
    trimesh.creation.box((1, 2, 3)).export(root.mkdir() or root / "good_box.obj")
    trimesh.creation.icosphere(2).export(root / "sub" / "good_sphere.ply") if (root / "sub").mkdir() is None else None
    _write(root / "empty.obj", b"")
    _write(root / "garbage.stl", b"\x00\x01 this is not an stl file at all \xff" * 3)
    _write(root / "nan.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    _write(root / "points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    _write(root / "flat.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
    return root


def test_bad_meshes_are_skipped_with_reasons(bad_folder, tmp_path):
    data = DataConfig(name="bad", source="folder", root=str(bad_folder), validation_fraction=0.0, test_fraction=0.0)
    sources = list_sources(data)
    assert sorted(s.id for s in sources) == ["empty", "flat", "garbage", "good_box", "good_sphere", "nan", "points"]
    store = store_for(EncoderConfig(resolution=16), tmp_path / "cache")
    report = encode_sources(sources, store, workers=2, progress=False)
    assert sorted(report.keys) == ["good_box", "good_sphere"]
    reasons = {Path(f["source"]).stem: f["reason"] for f in report.failures}
    assert set(reasons) == {"empty", "flat", "garbage", "nan", "points"}
    assert "empty file" in reasons["empty"]
    assert "NaN" in reasons["nan"]
    assert "no faces" in reasons["points"] or "empty" in reasons["points"]
    assert "zero volume" in reasons["flat"] or "no interior" in reasons["flat"]
    assert all(str(bad_folder) in f["source"] for f in report.failures)
    # the failures are remembered and reported again without recomputation
    again = encode_sources(sources, store, workers=0, progress=False)
    assert again.computed == 0 and again.reused == 2 and len(again.failures) == 5
    # and the artifact builds from the good ones, listing the bad ones
    art = prepare_artifact(data, EncoderConfig(resolution=16, workers=0, store_projected="full"), tmp_path / "cache", progress=False)
    meta = json.loads((art / "meta.json").read_text())
    assert meta["num_fit"] == 2 and len(meta["failures"]) == 5
    # alpha mode splits the 7 listed files before encoding any: the bad ones drop out of their splits
    art = prepare_artifact(data, EncoderConfig(resolution=16, workers=0), tmp_path / "cache", progress=False)
    meta = json.loads((art / "meta.json").read_text())
    assert sum(meta[f"num_{s}"] for s in ("fit", "projected", "validation", "test")) == 2 and len(meta["failures"]) == 5


def test_load_mesh_names_the_file(tmp_path):
    p = _write(tmp_path / "nan.off", "OFF\n3 1 0\n0 0 0\n1 0 0\nnan 1 0\n3 0 1 2\n")
    with pytest.raises(MeshError, match=str(p)):
        load_mesh(p)
    with pytest.raises(MeshError, match="does not exist"):
        load_mesh(tmp_path / "missing.obj")


def test_store_key_depends_on_settings_and_content(tmp_path):
    s1 = encoder_settings(EncoderConfig(resolution=R))
    s2 = encoder_settings(EncoderConfig(resolution=R, tanh_scale=2.0))
    a, b = CoefficientStore(tmp_path / "a", s1), CoefficientStore(tmp_path / "b", s2)
    src = ShapeSource(id="chairs_00000", family="chairs", index=0)
    assert a.key(src.fingerprint()) != b.key(src.fingerprint())
    other = ShapeSource(id="chairs_00000", family="chairs", index=0, seed=1)
    assert a.key(src.fingerprint()) != a.key(other.fingerprint())
    with pytest.raises(ValueError, match="other encoder settings"):
        CoefficientStore(tmp_path / "a", s2)


_WORKER = """
import sys
from spodify.config import EncoderConfig
from spodify.data.sources import procedural_sources
from spodify.encoder.encode import store_for
from spodify.pipeline.prepare import encode_sources
store = store_for(EncoderConfig(resolution={R}), sys.argv[1])
encode_sources(procedural_sources("chairs", {n}, 0), store, workers=0, progress=False)
"""


def test_killed_store_resumes_identical_to_uninterrupted(tmp_path):
    n = 10
    sources = [ShapeSource(id=f"chairs_{i:05d}", family="chairs", index=i) for i in range(n)]
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", _WORKER.format(R=R, n=n), str(killed)])
    deadline = time.time() + 120

    def rows_done() -> int:  # whole rows only: a writer's temporary (.<key>.npy.*.npy) matches *.npy too
        return sum(not p.name.startswith(".") for p in killed.glob("stores/*/rows/*/*.npy"))

    while time.time() < deadline and rows_done() < 3:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = rows_done()
    assert 3 <= partial < n, "the worker finished before it could be interrupted"
    # what a kill in the middle of a row leaves: its temporaries (made here, so the sweep is always exercised)
    row_dir = next(killed.glob("stores/*/rows/*/*.npy")).parent
    (row_dir / ".0123.npy.killed.npy").write_bytes(b"\x93NUMPY")
    (row_dir / ".0123.json.killed.tmp").write_text("{")

    store = store_for(EncoderConfig(resolution=R), killed)
    resumed = encode_sources(sources, store, workers=0, progress=False)
    assert resumed.reused == partial and resumed.computed == n - partial and not resumed.failures

    clean_store = store_for(EncoderConfig(resolution=R), tmp_path / "clean")
    clean = encode_sources(sources, clean_store, workers=2, progress=False)
    assert clean.keys == resumed.keys
    for key in clean.keys.values():
        np.testing.assert_array_equal(store.load(key), clean_store.load(key))
    assert not list(killed.glob("stores/*/rows/*/.*"))  # no temporary files left behind


def test_mesh_layouts(tmp_path):
    box = trimesh.creation.box((1, 1, 1))
    sn = tmp_path / "shapenet"
    box.export(_write(sn / "03001627" / "m1" / "model.obj", b"") and sn / "03001627" / "m1" / "model.obj")
    (sn / "02691156" / "m2" / "models").mkdir(parents=True)
    box.export(sn / "02691156" / "m2" / "models" / "model_normalized.obj")
    ids = [s.id for s in list_sources(DataConfig(source="shapenet", root=str(sn)))]
    assert ids == ["02691156_m2", "03001627_m1"]
    ids = [s.id for s in list_sources(DataConfig(source="shapenet", root=str(sn), categories=["03001627"]))]
    assert ids == ["03001627_m1"]
    mn = tmp_path / "modelnet"
    for split in ("train", "test"):
        (mn / "chair" / split).mkdir(parents=True)
        box.export(mn / "chair" / split / f"chair_{split}.off")
    assert [s.id for s in list_sources(DataConfig(source="modelnet", root=str(mn), split="train"))] == ["chair_train"]
    assert len(list_sources(DataConfig(source="modelnet", root=str(mn)))) == 2
    with pytest.raises(FileNotFoundError, match="not a directory"):
        list_sources(DataConfig(source="folder", root=str(tmp_path / "nope")))
    with pytest.raises(ValueError, match="unknown procedural family"):
        list_sources(DataConfig(family="lamps"))


def test_decode_full_rank_box_lands_in_normalised_frame():
    settings = encoder_settings(EncoderConfig(resolution=R))
    box = trimesh.creation.box((0.2, 0.5, 0.3))
    row, t = encode_mesh(box, settings)
    mesh = decode_coefficients(row[None], settings, lowpass_shape(R))[0]
    assert mesh.is_watertight and mesh.volume > 0
    target = t.apply(box.vertices)
    np.testing.assert_allclose(mesh.bounds, [target.min(0), target.max(0)], atol=1.0 / R)
    assert mesh.volume == pytest.approx(trimesh.Trimesh(target, box.faces).volume, rel=0.05)


@pytest.mark.cgal
def test_signs_on_a_mesh_with_holes(cgal_meshes):
    """elephant-with-holes is elephant.off with 18 % of its area cut away: the sign must
    still match the inside of the closed elephant almost everywhere."""
    holes = load_mesh(cgal_meshes / "elephant-with-holes.off")
    closed = load_mesh(cgal_meshes / "elephant.off")
    t = normalization_transform(closed.vertices, 0.05)
    res = 48
    sdf = sdf_grid(t.apply(holes.vertices), holes.faces, res).reshape(-1)
    truth = winding_number(t.apply(closed.vertices), closed.faces, grid_points(res)) > 0.5
    wrong = np.mean((sdf < 0) != truth)
    assert truth.mean() > 0.02  # the elephant fills 3.4 % of its box
    # measured: 0.045 % of all voxels (1.3 % of the interior's count), all next to the holes
    assert wrong < 0.002, f"{wrong:.3%} of signs disagree with the closed elephant"
    near = np.abs(sdf) < 2.0 / res
    assert np.all(((sdf < 0) == truth)[~near]), "a sign away from the surface is wrong"


@pytest.mark.cgal
@pytest.mark.slow
def test_full_rank_reconstruction_of_real_meshes_is_close(cgal_meshes, tmp_path):
    """cow/elephant/fandisk at R=64 through a 3-shape basis, full rank: the low-pass floor."""
    from spodify.encoder.artifact import SpectralArtifact
    from spodify.pipeline.reconstruct import reconstruct_sources

    folder = tmp_path / "real"
    folder.mkdir()
    for name in ("cow", "elephant", "fandisk"):
        os.symlink(cgal_meshes / f"{name}.off", folder / f"{name}.off")
    data = DataConfig(name="cgal", source="folder", root=str(folder), validation_fraction=0.0, test_fraction=0.0)
    art = SpectralArtifact.load(prepare_artifact(data, EncoderConfig(resolution=64, workers=0), tmp_path / "c", progress=False))
    alphas = dict(zip(art.ids, art.features))
    rows = reconstruct_sources(list_sources(data), art, art.rank, tmp_path / "out", alphas, "fit", progress=False)
    chamfer = np.array([r["chamfer"] for r in rows])
    assert np.all(chamfer < 2e-4), chamfer
    assert all(r["iou"] > 0.9 for r in rows)
    assert all((tmp_path / "out" / f"{n}.obj").exists() for n in ("cow", "elephant", "fandisk"))


def test_nearly_flat_triangles_give_finite_rows():
    """chairs_00079 has a sliver triangle on which point-cloud-utils' barycentrics are NaN."""
    from spodify.data.procedural import generate_shape

    row, _ = encode_mesh(generate_shape("chairs", 79, 0), encoder_settings(EncoderConfig(resolution=R)))
    assert np.all(np.isfinite(row))


def test_encode_mesh_equals_the_reference_stages():
    """encode_mesh's fused sign + limiter pass and compiled DWT against the stages one by one
    (sdf_grid → apply_limiter → PyWavelets dwtn): equal to float32 round-off."""
    import pywt

    from spodify.data.procedural import generate_shape
    from spodify.encoder.limiter import apply_limiter

    mesh = generate_shape("chairs", 0, 0)
    settings = encoder_settings(EncoderConfig(resolution=R))
    row, transform = encode_mesh(mesh, settings)
    sdf = sdf_grid(transform.apply(mesh.vertices), mesh.faces, R)
    g = apply_limiter(sdf, settings["limiter"], settings["tanh_scale"], settings["clip_value"])
    ref = pywt.dwtn(g.astype(np.float64), settings["wavelet"], mode=settings["wavelet_mode"])["aaa"]
    np.testing.assert_allclose(row, ref.reshape(-1), rtol=0, atol=2e-6)


def _blas_threads() -> int:
    from threadpoolctl import threadpool_info

    return max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")


def test_encoder_workers_run_one_blas_thread():
    """A forked encoder worker inherits a BLAS pool already sized by the parent (OMP_NUM_THREADS is read
    only when the library loads): `_init_worker` must shrink it to one thread, or two workers with two
    BLAS threads each fight over two cores in every projection α = C V."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from threadpoolctl import threadpool_limits

    from spodify.pipeline.prepare import _init_worker

    with threadpool_limits(2):  # what the parent has on a 2-core machine
        assert _blas_threads() == 2
        with ProcessPoolExecutor(2, mp_context=get_context("fork"), initializer=_init_worker) as pool:
            assert list(pool.map(_blas_threads_of, range(2))) == [1, 1]
        with ProcessPoolExecutor(1, mp_context=get_context("fork")) as pool:  # the control: without it, two
            assert pool.submit(_blas_threads_of, 0).result() == 2


def _blas_threads_of(_: int) -> int:
    return _blas_threads()
