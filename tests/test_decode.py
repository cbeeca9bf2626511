"""Decoding: α / coefficients → limited field → marching cubes, in the normalised frame (cell centres).

An analytic off-centre sphere is encoded (limiter → DWT low-pass) and decoded for every
limiter: the mesh must land where the sphere is, to a small fraction of a voxel.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from spodify.encoder.decode import decode_coefficients, field_to_mesh
from spodify.encoder.limiter import LIMITERS, apply_limiter, surface_level
from spodify.encoder.wavelet import dwt_lowpass, idwt_lowpass_torch

R = 32
CENTRE = np.array([0.08, -0.05, 0.03])
RADIUS = 0.27


def sphere_sdf(R: int = R) -> np.ndarray:
    x = (np.arange(R) + 0.5) / R - 0.5  # cell centres, as spodify.encoder.sdf
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    return (np.sqrt((X - CENTRE[0]) ** 2 + (Y - CENTRE[1]) ** 2 + (Z - CENTRE[2]) ** 2) - RADIUS).astype(np.float32)


def _check_sphere(mesh, tol_centre: float, tol_radius: float) -> None:
    assert mesh is not None and len(mesh.faces) > 100 and mesh.is_watertight
    c = mesh.vertices.mean(0)
    np.testing.assert_allclose(c, CENTRE, atol=tol_centre)  # a half-voxel shift is 0.5/R = 0.016
    r = np.linalg.norm(mesh.vertices - CENTRE, axis=1)
    assert abs(r.mean() - RADIUS) < tol_radius and r.std() < 0.01
    assert mesh.volume > 0  # outward normals


def test_field_to_mesh_puts_the_surface_at_cell_centre_coordinates():
    f = sphere_sdf()
    _check_sphere(field_to_mesh(f, 0.0), tol_centre=1e-3, tol_radius=2e-3)
    assert field_to_mesh(f, 10.0) is None  # level never crossed


@pytest.mark.parametrize("limiter", LIMITERS)
def test_encode_decode_round_trip_for_every_limiter(limiter):
    """limiter → DWT low-pass → inverse (numpy and torch) → marching cubes at g(0)."""
    settings = {"resolution": R, "wavelet": "coif1", "wavelet_mode": "symmetric", "limiter": limiter}
    g = apply_limiter(sphere_sdf(), limiter, tanh_scale=1.0, clip_value=0.1)
    coeffs = dwt_lowpass(g, "coif1", "symmetric")
    (mesh,) = decode_coefficients(coeffs.reshape(1, -1), settings, coeffs.shape)
    _check_sphere(mesh, tol_centre=2e-3, tol_radius=0.25 / R)
    field_t = idwt_lowpass_torch(torch.from_numpy(coeffs)[None], R, "coif1", "symmetric")[0].numpy()
    mesh_t = field_to_mesh(field_t, surface_level(limiter))
    np.testing.assert_allclose(mesh_t.vertices.mean(0), mesh.vertices.mean(0), atol=1e-4)
    assert mesh_t.volume == pytest.approx(mesh.volume, rel=1e-3)
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * RADIUS**3, rel=0.05)


@pytest.fixture(scope="module")
def decoded_chairs():
    """Six procedural chairs encoded at 64³ with k = 1 (experiment=chairs64's encoder: its fields have
    voxels exactly at the level, which the merge test needs) and decoded to limited fields."""
    from spodify.config import EncoderConfig
    from spodify.data.procedural import generate_shape
    from spodify.encoder.encode import encode_mesh, encoder_settings
    from spodify.encoder.wavelet import LowpassIDWT, lowpass_shape

    settings = encoder_settings(EncoderConfig(resolution=64, tanh_scale=1.0))
    c = lowpass_shape(64, settings["wavelet"], settings["wavelet_mode"])
    rows = np.stack([encode_mesh(generate_shape("chairs", i, 0), settings)[0] for i in range(6)])
    fields = LowpassIDWT(64, settings["wavelet"], settings["wavelet_mode"])(torch.from_numpy(rows).float().view(-1, *c))
    return fields.numpy(), surface_level(settings["limiter"])


def _reference_mesh(field, level):
    """The decoder before the crop: marching cubes on the whole grid, trimesh with process=True, less
    the faces the merge collapsed (two corners on one grid point)."""
    from skimage.measure import marching_cubes
    from trimesh import Trimesh

    from spodify.data.meshio import drop_collapsed_faces

    R = field.shape[0]
    verts, faces, _, _ = marching_cubes(field, level=level, spacing=(1.0 / R,) * 3, gradient_direction="descent")
    mesh = Trimesh(vertices=verts + (0.5 / R - 0.5), faces=faces, process=True)
    mesh.metadata["merged"] = len(verts) - len(mesh.vertices)
    return drop_collapsed_faces(mesh)


def test_marching_cubes_on_the_surface_box_gives_the_whole_grid_mesh(decoded_chairs, monkeypatch):
    """Cropped to `surface_box`: the same faces (same order), the same vertices up to the
    box offset and float32 rounding of the voxel coordinate, the same processing state, and
    trimesh's processing never called (`mesh_from_marching_cubes` merges the few coincident
    vertices itself: voxels exactly at the level, which these chairs have)."""
    from trimesh import Trimesh

    from spodify.encoder.decode import surface_box

    fields, level = decoded_chairs
    processed, merged = [], 0
    for field in fields:
        with monkeypatch.context() as mp:
            mp.setattr(Trimesh, "process", lambda self, *a, **k: processed.append(1) or self)
            field_to_mesh(field, level)
        assert not processed
        box = surface_box(field, level)
        assert box is not None and np.prod([b.stop - b.start for b in box]) < 0.8 * field.size  # it crops
        ref = _reference_mesh(field, level)
        merged += ref.metadata["merged"]
        for mesh in (field_to_mesh(field, level), field_to_mesh(field, level, crop=False)):
            np.testing.assert_array_equal(mesh.faces, ref.faces)
            assert mesh.faces.dtype == ref.faces.dtype and mesh.vertices.dtype == ref.vertices.dtype
            # float32 voxel coordinates (< R) carry ≤ R · 2⁻²⁴ voxels of rounding each: ≤ 2⁻²³ of the box
            np.testing.assert_allclose(mesh.vertices, ref.vertices, rtol=0, atol=2.0**-23)
            assert mesh.metadata["processed"] and mesh.is_watertight == ref.is_watertight
        # no crop: bitwise the same
        np.testing.assert_array_equal(field_to_mesh(field, level, crop=False).vertices, ref.vertices)
    assert merged > 0  # the merge path is exercised


def test_surface_box_edges_and_empty_fields():
    from spodify.encoder.decode import surface_box

    f = np.ones((16, 16, 16), dtype=np.float32)
    assert surface_box(f, 0.0) is None and field_to_mesh(f, 0.0) is None
    f[0, 5, 15] = -1.0  # inside voxel on the grid border: the box is clipped, the mesh still the full grid's
    assert surface_box(f, 0.0) == (slice(0, 3), slice(3, 8), slice(13, 16))
    ref = _reference_mesh(f, 0.0)
    mesh = field_to_mesh(f, 0.0)
    np.testing.assert_array_equal(mesh.faces, ref.faces)
    np.testing.assert_allclose(mesh.vertices, ref.vertices, rtol=0, atol=1e-7)
    assert surface_box(-f, 0.0) is not None and surface_box(f, 2.0) is None


def test_crop_is_a_copy_even_when_the_box_is_the_whole_grid():
    """The overlapped decoder reuses one field buffer for the next object while this one is meshed:
    a crop must never be a view of it, also where the surface box is the whole grid."""
    from spodify.encoder.decode import crop_to_surface

    f = np.ones((12, 12, 12), dtype=np.float32)
    f[0, 0, 0] = f[-1, -1, -1] = -1.0  # inside voxels at opposite corners: the box is every voxel
    sub, corner = crop_to_surface(f, 0.0)
    assert sub.shape == f.shape and not corner.any()
    assert not np.shares_memory(sub, f) and sub.flags.c_contiguous


def test_skipping_trimesh_processing_only_where_it_changes_nothing():
    """A field equal to the level on grid points puts vertices on the grid, where trimesh's
    merge does act: there the decoder processes as before (same mesh as process=True)."""
    from trimesh import Trimesh

    from spodify.encoder.decode import mesh_from_marching_cubes

    R = 16
    i = np.arange(R, dtype=np.float32)
    f = (np.abs(i[:, None, None] - 8) + np.abs(i[None, :, None] - 7) + np.abs(i[None, None, :] - 8)).astype(np.float32)
    mesh = field_to_mesh(f, 4.0)  # the octahedron |x| + |y| + |z| = 4 through grid points
    ref = _reference_mesh(f, 4.0)
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(f, level=4.0, spacing=(1.0 / R,) * 3, gradient_direction="descent")
    verts = verts + (0.5 / R - 0.5)
    assert len(Trimesh(verts, faces, process=True).vertices) < len(verts)  # the merge acts here
    np.testing.assert_array_equal(mesh.faces, ref.faces)
    np.testing.assert_allclose(mesh.vertices, ref.vertices, rtol=0, atol=1e-7)
    direct = mesh_from_marching_cubes(verts, faces)
    np.testing.assert_array_equal(direct.vertices, ref.vertices)
    np.testing.assert_array_equal(direct.faces, ref.faces)


def test_decoder_fields_and_meshes_match_the_pywavelets_path(decoded_chairs):
    """SpectralDecoder (α V_dᵀ, LowpassIDWT into reused buffers, cropped marching cubes) against
    the per-shape PyWavelets path on the same features; repeated calls give the same meshes,
    with or without the helper thread, across batch boundaries (5 objects in batches of 2)."""
    from spodify.encoder.decode import SpectralDecoder, coefficients_to_field, decode_coefficients
    from spodify.encoder.wavelet import lowpass_shape

    settings = {"resolution": 32, "wavelet": "coif1", "wavelet_mode": "symmetric", "limiter": "tanh"}
    c = lowpass_shape(32)
    rng = np.random.default_rng(0)
    g = apply_limiter(sphere_sdf(), "tanh", tanh_scale=4.0)
    C = np.stack([dwt_lowpass(g, "coif1")] + [dwt_lowpass(np.roll(g, s, axis=s % 3), "coif1") for s in (1, 2, 3, 4)])
    C = C.reshape(len(C), -1)
    V, _ = np.linalg.qr(np.concatenate([C.T, rng.normal(size=(C.shape[1], 3))], axis=1))  # (m, 8)
    alpha = (C @ V).astype(np.float32)

    class Art:
        meta = {"row_settings": settings}
        coeff_shape = c

        @staticmethod
        def check_d(d):
            return d

        @staticmethod
        def basis(d):
            return V[:, :d]

    dec = SpectralDecoder(Art(), 8)
    fields = dec.fields(alpha).numpy()
    ref_fields = np.stack([coefficients_to_field(a @ V.T, settings, c) for a in alpha])
    assert np.abs(fields - ref_fields).max() < 1e-5
    refs = decode_coefficients(alpha @ V.T, settings, c)
    for overlap in (True, False, True):  # the helper thread changes nothing; buffers reused across calls
        meshes = dec.meshes(alpha, batch_size=2, overlap=overlap)
        assert len(meshes) == len(refs)
        for mesh, ref in zip(meshes, refs):
            np.testing.assert_array_equal(mesh.faces, ref.faces)
            np.testing.assert_allclose(mesh.vertices, ref.vertices, rtol=0, atol=1e-5)
    assert dec.meshes(np.zeros((0, 8), dtype=np.float32)) == []
