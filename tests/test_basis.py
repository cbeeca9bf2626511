"""SVD identities on a real store of procedural shapes, and the artifact on disk."""

import json

import numpy as np
import pytest

from spodify.config import DataConfig, EncoderConfig
from spodify.encoder.artifact import SpectralArtifact, artifact_is_complete, save_artifact
from spodify.encoder.basis import fit_spectral_basis, project, reconstruct, truncation_errors
from spodify.encoder.encode import project_meshes, store_for
from spodify.pipeline.prepare import prepare_artifact

R = 32


@pytest.fixture(scope="module")
def artifact(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    data = DataConfig(name="chairs", family="chairs", num_shapes=14, validation_fraction=0.1, test_fraction=0.2)
    enc = EncoderConfig(resolution=R, workers=2, store_projected="full")  # the tests read every split's full row
    path = prepare_artifact(data, enc, cache, progress=False)
    return SpectralArtifact.load(path), data, enc, cache


def _X(artifact, enc, cache):
    art = artifact
    return store_for(enc, cache).matrix(art.meta["row_keys"]["fit"])


def test_artifact_shapes_and_split(artifact):
    art, data, enc, cache = artifact
    val, test = art.split_ids("validation"), art.split_ids("test")
    assert len(art.ids) + len(val) + len(test) == 14 and art.split_ids("projected") == []
    assert (len(val), len(test)) == (1, 3) and not set(art.ids) & set(val) and not set(art.ids) & set(test) and not set(val) & set(test)
    assert art.features.shape == (len(art.ids), art.rank)
    assert art.basis().shape == (18**3, art.rank)
    assert np.all(np.diff(art.singular_values) <= 0)
    assert art.meta["coeff_shape"] == [18, 18, 18] and art.meta["limiter"] == "tanh"
    for name in ("spectrum.csv", "reconstruction_error.csv", "spectrum.png", "meta.json"):
        assert (art.root / name).exists()


def test_basis_is_orthonormal(artifact):
    V = np.asarray(artifact[0].basis(), dtype=np.float64)
    np.testing.assert_allclose(V.T @ V, np.eye(V.shape[1]), atol=1e-5)


def test_eckart_young_on_real_store(artifact):
    art, _, enc, cache = artifact
    X = _X(art, enc, cache).rows(0, len(art.ids)).astype(np.float64)
    tail = truncation_errors(art.singular_values, float((X**2).sum()))
    for d in (1, 3, 6, art.rank - 1):
        err = ((X - reconstruct(art.features[:, :d], art.basis(d)).astype(np.float64)) ** 2).sum()
        assert err == pytest.approx(tail[d], rel=1e-3, abs=1e-6 * tail[0])
    np.testing.assert_allclose(art.singular_values, np.linalg.svd(X, compute_uv=False)[: art.rank], rtol=1e-5)


def test_full_rank_reconstruction_reproduces_stored_rows(artifact):
    art, _, enc, cache = artifact
    X = _X(art, enc, cache).rows(0, len(art.ids))
    rec = reconstruct(art.features, art.basis())
    assert np.abs(rec - X).max() < 1e-4 * np.abs(X).max()


def test_projecting_a_training_mesh_gives_back_its_alpha(artifact):
    art, data, _, _ = artifact
    from spodify.data.sources import list_sources

    by_id = {s.id: s for s in list_sources(data)}
    alpha = project_meshes([by_id[art.ids[2]].load()], art)
    np.testing.assert_allclose(alpha[0], art.features[2], atol=1e-4 * np.abs(art.features[2]).max())


@pytest.mark.parametrize("split", ["validation", "test"])
def test_reference_features_are_projections(artifact, split):
    art, _, enc, cache = artifact
    keys = art.meta["row_keys"][split]
    H = store_for(enc, cache).matrix(keys).rows(0, len(keys))
    np.testing.assert_allclose(project(H, art.basis()), art.rows(split)[0], rtol=1e-6, atol=1e-8)


def test_artifact_is_reused_and_keyed_by_settings(artifact):
    art, data, enc, cache = artifact
    again = prepare_artifact(data, enc, cache, progress=False)
    assert again == art.root
    other = prepare_artifact(data, EncoderConfig(resolution=R, workers=0, limiter="clip"), cache, progress=False)
    assert other != art.root and SpectralArtifact.load(other).meta["limiter"] == "clip"


def test_streaming_blocks_equal_in_memory():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(30, 8)) @ rng.normal(size=(8, 1000)) + 1e-3 * rng.normal(size=(30, 1000))
    a = fit_spectral_basis(X, progress=False)
    b = fit_spectral_basis(lambda s, e: X[:, s:e], n=30, m=1000, block_columns=77, progress=False)
    np.testing.assert_allclose(a.singular_values, b.singular_values, rtol=1e-7)
    np.testing.assert_allclose(a.features, b.features, atol=1e-6)
    c = fit_spectral_basis(X, max_rank=5, progress=False)
    assert c.features.shape == (30, 5)


def test_basis_written_to_memmap_and_interrupted_artifact_not_loaded(tmp_path):
    rng = np.random.default_rng(1)
    X = rng.normal(size=(10, 300))
    b = fit_spectral_basis(X, basis_out=tmp_path / "basis.npy", progress=False)
    assert isinstance(b.basis, np.memmap)
    art = save_artifact(tmp_path, b, [f"s{i}" for i in range(10)], {"coeff_shape": [1, 1, 300]})
    assert artifact_is_complete(tmp_path) and art.rank == 10
    h = art.content_hash
    (tmp_path / "content_hash.txt").unlink()  # as if killed before the last write
    assert not artifact_is_complete(tmp_path)
    meta = json.loads((tmp_path / "meta.json").read_text())
    meta["note"] = "changed"
    art2 = save_artifact(tmp_path, b, [f"s{i}" for i in range(10)], meta)
    assert art2.content_hash != h
    with pytest.raises(ValueError, match="outside 1..10"):
        art2.basis(11)
    with pytest.raises(FileNotFoundError, match="missing"):
        SpectralArtifact.load(tmp_path / "nowhere")


def test_torch_decoder_matches_reference_path(artifact):
    from spodify.encoder.decode import SpectralDecoder, coefficients_to_field

    art = artifact[0]
    dec = SpectralDecoder(art, 6)
    fields = dec.fields(art.features[:2, :6]).numpy()
    C = reconstruct(art.features[:2, :6], art.basis(6))
    for i in range(2):
        ref = coefficients_to_field(C[i], art.meta["row_settings"], art.coeff_shape)
        assert np.abs(fields[i] - ref).max() < 1e-5
    meshes = dec.meshes(art.features[:3, :6], batch_size=2)
    assert len(meshes) == 3 and all(m is not None and m.volume > 0 for m in meshes)


def test_non_finite_rows_are_named():
    X = np.ones((4, 10))
    X[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"rows \[2\]"):
        fit_spectral_basis(X, progress=False)


def test_basis_file_equals_in_memory_basis_and_partial_files_never_land(tmp_path):
    from spodify.encoder.basis import BasisFileWriter

    rng = np.random.default_rng(2)
    X = rng.normal(size=(12, 500)).astype(np.float32)
    mem = fit_spectral_basis(X, block_columns=64, progress=False)
    disk = fit_spectral_basis(lambda a, b: X[:, a:b], n=12, m=500, basis_out=tmp_path / "basis.npy", block_columns=64, progress=False)
    np.testing.assert_array_equal(np.asarray(disk.basis), mem.basis)  # same blocks, same float32 products
    assert not list(tmp_path.glob(".basis.npy.*"))  # the temporary was renamed, nothing left over
    w = BasisFileWriter(tmp_path / "other.npy", m=10, rank=3)
    w.write(np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"\(k, 3\)"):
        w.write(np.zeros((2, 2)))
    with pytest.raises(RuntimeError, match="4 of 10 rows"):
        w.finish()
    assert not (tmp_path / "other.npy").exists() and not list(tmp_path.glob(".other.npy.*"))

    def failing(a, b):
        if a >= 128:
            raise OSError("disk gone")
        return X[:, a:b]

    with pytest.raises(OSError, match="disk gone"):
        fit_spectral_basis(failing, n=12, m=500, basis_out=tmp_path / "third.npy", block_columns=64, progress=False)
    assert not list(tmp_path.glob("*third*")) and not list(tmp_path.glob(".third*"))


def test_store_columns_read_the_rows_and_name_a_truncated_file(artifact):
    art, data, enc, cache = artifact
    X = _X(art, enc, cache)
    rows = np.stack([np.load(p) for p, _, _ in X._files])
    np.testing.assert_array_equal(X.columns(100, 1234), rows[:, 100:1234])
    np.testing.assert_array_equal(X.columns(0, X.shape[1]), rows)
    path = X._files[0][0]
    import shutil

    shutil.copy(path, path + ".bak")
    try:
        with open(path, "r+b") as fh:
            fh.truncate(X._files[0][1] + 400)  # header + 100 floats
        with pytest.raises(ValueError, match="truncated coefficient row"):
            X.columns(50, 300)
    finally:
        shutil.move(path + ".bak", path)


def test_split_ids_is_one_seeded_permutation_validation_first():
    """split_ids: validation = the first round(v·n) of rng(seed).permutation(n), test the next
    round(t·n), the rest training candidates; disjoint, each in the order of the ids."""
    from spodify.pipeline.prepare import split_ids

    ids = [f"s{i:03d}" for i in range(57)]
    cand, val, test = split_ids(ids, 0.1, 0.2, seed=3)
    perm = np.random.default_rng(3).permutation(57)
    assert set(val) == {ids[i] for i in perm[:6]} and set(test) == {ids[i] for i in perm[6:17]}
    assert (len(cand), len(val), len(test)) == (40, 6, 11)
    assert sorted(cand + val + test) == ids and val == sorted(val) and test == sorted(test)
    # the validation split is the set heldout_fraction held out before the named splits
    old_heldout = set(np.asarray(ids, dtype=object)[np.random.default_rng(3).permutation(57)[: round(0.1 * 57)]].tolist())
    assert set(val) == old_heldout
    assert split_ids(ids, 0.1, 0.2, seed=4) != (cand, val, test)  # another seed, another split
    with pytest.raises(ValueError, match="must stay below 1"):
        split_ids(ids, 0.5, 0.5, seed=0)


def test_save_artifact_refuses_a_shape_in_two_splits(tmp_path):
    X = np.random.default_rng(0).standard_normal((6, 20))
    basis = fit_spectral_basis(X[:4], progress=False)
    alpha = project(X[4:], basis.basis)
    with pytest.raises(ValueError, match="'a' is in both the fit and the test split"):
        save_artifact(tmp_path / "a", basis, ["a", "b", "c", "d"], {"coeff_shape": [20, 1, 1]}, {"test": (alpha, ["a", "e"])})
    with pytest.raises(ValueError, match="split validation has 2 rows of α but 1 ids"):
        save_artifact(tmp_path / "b", basis, ["a", "b", "c", "d"], {"coeff_shape": [20, 1, 1]}, {"validation": (alpha, ["e"])})
    art = save_artifact(tmp_path / "c", basis, ["a", "b", "c", "d"], {"coeff_shape": [20, 1, 1]}, {"validation": (alpha[:1], ["e"]), "test": (alpha[1:], ["f"])})
    assert art.split_ids("projected") == [] and art.rows("test")[1] == ["f"]
    np.testing.assert_array_equal(SpectralArtifact.load(art.root).rows("validation")[0], alpha[:1])


def test_an_artifact_from_before_the_named_splits_is_named(tmp_path):
    from spodify.encoder.artifact import ArtifactFormatError

    (tmp_path / "heldout_features.npy").write_bytes(b"")
    with pytest.raises(ArtifactFormatError, match="before the named splits.*rebuild it"):
        SpectralArtifact.load(tmp_path)
