"""Artifact pictures: DWT bases through the inverse DWT, α in PCA / t-SNE, the diffusion map."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import trimesh

from spodify.config import DataConfig, EncoderConfig
from spodify.data.procedural import generate_shape
from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.store import CoefficientStore
from spodify.pipeline.prepare import prepare_artifact
from spodify.viz.pictures import (
    _columns_and_mean,
    alpha_pca,
    basis_columns,
    basis_meshes,
    plot_diffusion_map,
    projected_rows,
    tsne_perplexity,
    tsne_rows,
    write_artifact_pictures,
)


@pytest.fixture(scope="module")
def artifact(tmp_path_factory) -> SpectralArtifact:
    """12 shapes (chairs, airplanes, tori) at R = 16; 3 validation shapes, projected."""
    root = tmp_path_factory.mktemp("pic-meshes")
    for i in range(4):
        generate_shape("chairs", i, 0).export(root / f"chair_{i}.obj")
        generate_shape("airplanes", i, 0).export(root / f"plane_{i}.obj")
        trimesh.creation.torus(0.5, 0.1 + 0.03 * i, major_sections=24, minor_sections=12).export(root / f"torus_{i}.obj")
    data = DataConfig(name="pic", source="folder", root=str(root), validation_fraction=0.25, test_fraction=0.0, seed=0)
    art = prepare_artifact(data, EncoderConfig(resolution=16, workers=0), tmp_path_factory.mktemp("pic-cache"), progress=False)
    return SpectralArtifact.load(art)


def _fit_rows(art: SpectralArtifact) -> np.ndarray:
    store = CoefficientStore(art.meta["store"], art.meta["row_settings"])
    X = store.matrix(art.meta["row_keys"]["fit"])
    return X.rows(0, X.shape[0]).astype(np.float64)


def test_basis_columns():
    assert basis_columns(3) == [1, 2, 3]
    assert basis_columns(4) == [1, 2, 3, 4]
    assert basis_columns(50) == [1, 2, 3, 4, 50]
    assert basis_columns(1000) == [1, 2, 3, 4, 99]


def test_basis_columns_and_mean_shape(artifact):
    cols, mean = _columns_and_mean(artifact, [0, 2, artifact.rank - 1])
    V = np.asarray(artifact.basis(), dtype=np.float64)
    np.testing.assert_array_equal(cols, V[:, [0, 2, artifact.rank - 1]])
    # ᾱ Vᵀ is the mean fit row (the fit rows lie in the span of V at full rank)
    np.testing.assert_allclose(mean, _fit_rows(artifact).mean(axis=0), atol=2e-5)


def test_basis_meshes(artifact):
    meshes, titles, ncols = basis_meshes(artifact)
    cols = basis_columns(artifact.rank)
    assert ncols == len(cols) and len(meshes) == len(titles) == 4 * len(cols)
    assert titles[0] == "v1 < 0.5 min" and titles[ncols] == "v1 > 0.5 max"
    lobes = meshes[: 2 * ncols]
    assert all(m is not None for m in lobes[1:ncols])  # each side of v2.. has its own level
    for m in (m for m in lobes if m is not None):  # in the normalised cube, framed by its corner markers
        np.testing.assert_allclose(m.bounds, [[-0.5] * 3, [0.5] * 3], atol=1e-9)
    # rows 3–4: the fit shapes at the extremes of α_k, decoded exactly (full rank)
    k = cols[1]
    lo_id = artifact.ids[int(np.argmin(artifact.features[:, k - 1]))]
    assert titles[2 * ncols + 1] == f"min a{k}: {lo_id}"
    assert all(m is not None and len(m.faces) > 0 for m in meshes[2 * ncols :])
    # the mean-mode variant: with no spread both rows decode the mean shape
    flat, t2, _ = basis_meshes(artifact, columns=[2], modes="mean", spread=0.0)
    assert t2[2:] == ["mean - 0sd v2", "mean + 0sd v2"]
    lo, hi = flat[2], flat[3]
    assert lo is not None and np.allclose(lo.vertices, hi.vertices)
    with pytest.raises(ValueError):
        basis_meshes(artifact, columns=[artifact.rank + 1])
    with pytest.raises(ValueError):
        basis_meshes(artifact, modes="median")


def test_alpha_pca_is_fitted_on_the_fit_shapes_only():
    rng = np.random.default_rng(0)
    fit = rng.normal(size=(30, 6)) * [5, 3, 1, 1, 1, 1]
    f2, p2, ratio = alpha_pca(fit, fit[:4])
    np.testing.assert_allclose(p2, f2[:4], atol=1e-12)  # a projected copy lands on its fit shape
    assert ratio[0] > ratio[1] > 0
    f2b, p2b, _ = alpha_pca(fit, 100.0 + fit[:4])  # far-away projected shapes do not move the PCA
    np.testing.assert_allclose(f2b, f2, atol=1e-12)
    assert np.abs(p2b).max() > 50
    assert alpha_pca(fit, np.zeros((0, 6)))[1].shape == (0, 2)


def test_tsne_perplexity():
    assert tsne_perplexity(1000) == 30.0
    assert tsne_perplexity(31) == 10.0
    assert tsne_perplexity(4) == 2.0


def _png(path: Path) -> np.ndarray:
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    return img


def test_write_artifact_pictures(artifact, tmp_path):
    out = write_artifact_pictures(artifact, tmp_path)
    assert set(out) == {"basis", "alpha_pca", "alpha_tsne"}  # no selection: no diffusion map
    for name, path in out.items():
        assert path == tmp_path / f"{name}.png"
        img = _png(path)
        assert (img[..., :3] < 0.9).any(axis=-1).mean() > 0.005, f"{name}.png is blank"
    ncols = len(basis_columns(artifact.rank))
    basis = _png(out["basis"])
    assert basis.shape[:2] == (4 * 224, ncols * 224)
    assert not list(tmp_path.glob("*.tmp*"))
    # the default location is the artifact directory
    assert write_artifact_pictures(artifact.root, which=["alpha_pca"]) == {"alpha_pca": artifact.root / "alpha_pca.png"}
    with pytest.raises(ValueError, match="unknown"):
        write_artifact_pictures(artifact, tmp_path, which=["spectrum"])


def test_diffusion_map_picture_from_selection_json(artifact, tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    Z = rng.normal(size=(9, 3))
    rec = {"embedding": Z.tolist(), "labels": [0, 0, 0, 1, 1, 1, 2, 2, 2], "representative_index": [0, 4, 8], "eigenvalues": [0.9, 0.5, 0.1]}
    sel = artifact.root / "selection.json"
    sel.write_text(json.dumps(rec))
    try:
        out = write_artifact_pictures(artifact, tmp_path, which=["diffusion_map"])
    finally:
        sel.unlink()
    assert out == {"diffusion_map": tmp_path / "diffusion_map.png"}
    _png(out["diffusion_map"])
    # what is drawn: every candidate at (ψ1, ψ2), one colour per cluster, the representatives as the stars
    figures = _drawn_figures(monkeypatch)
    p = plot_diffusion_map(Z, np.array(rec["labels"]), [0, 4, 8], tmp_path / "two.png")
    _png(p)
    points, stars = figures[-1].axes[0].collections[:2]
    np.testing.assert_allclose(points.get_offsets(), Z[:, :2])
    np.testing.assert_allclose(stars.get_offsets(), Z[[0, 4, 8], :2])
    colours = [tuple(c) for c in points.get_facecolors()]
    assert [len({colours[i] for i in range(k, k + 3)}) for k in (0, 3, 6)] == [1, 1, 1]  # one colour per cluster …
    assert len({colours[0], colours[3], colours[6]}) == 3  # … and a different one for each
    # with one coordinate only: ψ1 against 0
    p = plot_diffusion_map(Z[:, :1], np.array(rec["labels"]), [0, 4, 8], tmp_path / "one.png")
    _png(p)
    np.testing.assert_allclose(figures[-1].axes[0].collections[0].get_offsets(), np.c_[Z[:, 0], np.zeros(9)])


def _drawn_figures(monkeypatch) -> list:
    """The figures spodify.viz.pictures draws from now on (their artists stay inspectable after saving)."""
    import spodify.viz.pictures as pictures

    drawn: list = []
    real = pictures.new_figure
    monkeypatch.setattr(pictures, "new_figure", lambda *a, **k: drawn.append(real(*a, **k)) or drawn[-1])
    return drawn


def test_tsne_rows_keep_every_fit_row_and_subsample_the_projected(artifact):
    n_fit, n_proj = len(artifact.features), len(projected_rows(artifact))
    rows, first, groups, total = tsne_rows(artifact, max_points=10_000)
    assert (first, total, len(rows)) == (n_fit, n_fit + n_proj, n_fit + n_proj)
    rows, first, groups, total = tsne_rows(artifact, max_points=n_fit + 1, seed=3)
    assert len(rows) == n_fit + 1 and first == n_fit and total == n_fit + n_proj
    np.testing.assert_array_equal(rows[:n_fit], artifact.features)
    (idx, label, _), = groups  # this artifact projects only its validation shapes
    assert label.startswith("validation") and list(idx) == [0]
    assert n_proj == 3 and any(np.array_equal(rows[n_fit], p) for p in artifact.rows("validation")[0])


def test_novelty_histogram_is_drawn_by_viz_whole_or_absent(tmp_path):
    """The picture of spodify.metrics.novelty's numbers lives in viz (metrics draws nothing)."""
    import spodify.metrics as metrics
    from spodify.viz.novelty import novelty_histogram

    assert not hasattr(metrics, "novelty_histogram")
    rng = np.random.default_rng(0)
    out = novelty_histogram(rng.random(30), tmp_path / "sub" / "novelty.png", reference_distances=rng.random(12))
    assert out == tmp_path / "sub" / "novelty.png" and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["novelty.png"]  # no temporary file left behind
    assert matplotlib.image.imread(out).shape[:2] == (480, 720)  # 6 x 4 inches at 120 dpi
    with pytest.raises(ValueError, match="non-empty finite"):
        novelty_histogram(np.array([np.nan]), tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()
