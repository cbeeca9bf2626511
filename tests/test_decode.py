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
