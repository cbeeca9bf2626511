"""Spectral features → meshes: α V_dᵀ → inverse DWT (details zero) → marching cubes at g(0).

The linear part (α V_dᵀ and the inverse DWT) runs batched in torch, on a GPU when
one is given; marching cubes runs per shape on the CPU (scikit-image). Vertices are
mapped from voxel indices to the cell-centre convention of `sdf`
(x = (i + ½)/R − ½), so decoded meshes land in normalised coordinates.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh
from skimage.measure import marching_cubes
from tqdm.auto import tqdm

from spodify.encoder.limiter import surface_level
from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.wavelet import idwt_lowpass, idwt_lowpass_torch


def field_to_mesh(field: np.ndarray, level: float) -> trimesh.Trimesh | None:
    """Iso-surface of an (R, R, R) field at `level`, outward normals, in [-0.5, 0.5]³.

    The field is below `level` inside (negative-inside convention). None if the level
    is never crossed.
    """
    field = np.asarray(field, dtype=np.float32)
    if not (field.min() < level < field.max()):
        return None
    R = field.shape[0]
    verts, faces, _, _ = marching_cubes(field, level=level, spacing=(1.0 / R,) * 3, gradient_direction="descent")
    verts = verts + (0.5 / R - 0.5)
    return trimesh.Trimesh(vertices=verts, faces=faces, process=True)


def coefficients_to_field(coeffs: np.ndarray, settings: dict, coeff_shape: tuple[int, int, int]) -> np.ndarray:
    """(m,) low-pass coefficients → limited field (R, R, R) (PyWavelets reference path)."""
    return idwt_lowpass(
        np.asarray(coeffs).reshape(coeff_shape), settings["resolution"], settings["wavelet"], settings["wavelet_mode"]
    )


def decode_coefficients(coeffs: np.ndarray, settings: dict, coeff_shape, progress: bool = False) -> list[trimesh.Trimesh | None]:
    """(B, m) coefficient rows → meshes (None where no surface)."""
    level = surface_level(settings["limiter"])
    out = []
    for row in tqdm(np.atleast_2d(coeffs), desc="decode", disable=not progress, unit="mesh"):
        out.append(field_to_mesh(coefficients_to_field(row, settings, coeff_shape), level))
    return out


class SpectralDecoder:
    """Holds V_d on a device; turns batches of α (B, d) into fields and meshes."""

    def __init__(self, artifact: SpectralArtifact, d: int, device: str | torch.device = "cpu") -> None:
        self.settings = artifact.meta["row_settings"]
        self.coeff_shape = artifact.coeff_shape
        self.device = torch.device(device)
        V = artifact.basis(artifact.check_d(d))  # (m, d), memory-mapped
        # one copy, straight into the (d, m) layout (at R = 256, d = 512 that is 4.3 GB)
        self.Vt = torch.from_numpy(np.ascontiguousarray(np.asarray(V, dtype=np.float32).T)).to(self.device)
        self.level = surface_level(self.settings["limiter"])

    @torch.no_grad()
    def fields(self, alpha: np.ndarray | torch.Tensor) -> torch.Tensor:
        """(B, d) features → (B, R, R, R) float32 limited fields on the decoder's device."""
        a = torch.as_tensor(np.asarray(alpha) if not torch.is_tensor(alpha) else alpha, dtype=torch.float32)
        C = a.to(self.device) @ self.Vt
        C = C.view(-1, *self.coeff_shape)
        return idwt_lowpass_torch(C, self.settings["resolution"], self.settings["wavelet"], self.settings["wavelet_mode"])

    def meshes(self, alpha: np.ndarray, batch_size: int = 16, progress: bool = False) -> list[trimesh.Trimesh | None]:
        alpha = np.atleast_2d(np.asarray(alpha))
        out: list[trimesh.Trimesh | None] = []
        bar = tqdm(total=len(alpha), desc="decode", disable=not progress, unit="mesh")
        for a in range(0, len(alpha), batch_size):
            fields = self.fields(alpha[a : a + batch_size]).cpu().numpy()
            for f in fields:
                out.append(field_to_mesh(f, self.level))
                bar.update(1)
        bar.close()
        return out


def decode_features(
    alpha: np.ndarray, artifact: SpectralArtifact, progress: bool = True, device: str | torch.device = "cpu", batch_size: int = 16
) -> list[trimesh.Trimesh | None]:
    """(B, d) spectral features (not normalised) → meshes in normalised coordinates."""
    alpha = np.atleast_2d(alpha)
    return SpectralDecoder(artifact, alpha.shape[1], device).meshes(alpha, batch_size=batch_size, progress=progress)
