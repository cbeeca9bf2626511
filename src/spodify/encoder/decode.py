"""Spectral features → meshes: α V_dᵀ → inverse DWT (details zero) → marching cubes at g(0).

The linear part runs in torch, on a GPU when one is given: α V_dᵀ as one matmul per
batch (V_d read once per batch), the inverse DWT per object (`LowpassIDWT`: the detail
bands are zero, so it is a banded matrix per axis) into reused buffers. Marching cubes
runs per shape on the CPU (scikit-image, Lewiner), on the box of voxels around the level
only (`surface_box`), which gives the same mesh as the whole grid. Vertices are mapped
from voxel indices to the cell-centre convention of `sdf` (x = (i + ½)/R − ½), so decoded
meshes land in normalised coordinates. Timings: docs/performance.md, "Decoding at 256³".
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext

import numpy as np
import torch
import trimesh
from skimage.measure import marching_cubes
from tqdm.auto import tqdm

from spodify.data.meshio import drop_collapsed_faces
from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.limiter import surface_level
from spodify.encoder.wavelet import LowpassIDWT, idwt_lowpass


def surface_box(field: np.ndarray, level: float, margin: int = 1) -> tuple[slice, slice, slice] | None:
    """The voxel box that holds every marching-cubes cell the level crosses, plus `margin`
    voxels (clipped to the grid); None if the level is never crossed (min < level < max fails).

    A crossed cell (2 × 2 × 2 voxels) has a voxel at or below the level whichever way the
    cube index treats equality, so its lower corner lies in [first − 1, last] of the voxels
    ≤ level along each axis; the box is [first − 1 − margin, last + 1 + margin]. Three
    streaming reductions over the field (~4 ms each at 256³ on one core).
    """
    lo = field.min(axis=0)  # (R1, R2)
    if not (lo.min() < level < field.max()):
        return None
    below = lo <= level
    rows = field.reshape(field.shape[0], -1).min(axis=1) <= level
    box = []
    for mask, n in ((rows, field.shape[0]), (below.any(axis=1), field.shape[1]), (below.any(axis=0), field.shape[2])):
        idx = np.flatnonzero(mask)
        box.append(slice(max(0, int(idx[0]) - 1 - margin), min(n, int(idx[-1]) + 2 + margin)))
    return tuple(box)


def mesh_from_marching_cubes(verts: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """`trimesh.Trimesh(verts, faces, process=True)` less the faces the merge collapsed, at a fraction of the cost.

    process=True drops non-finite values, then merges vertices whose coordinates round to the
    same multiple of 10^-digits (trimesh.tol.merge), keeping the first of each in order and
    re-indexing the faces. Marching cubes' vertices are all referenced and are distinct
    except where the field equals the level on a grid point (one voxel in a 64³ chair; more
    at 256³, float32 at −½ has a coarse grid). So: round as trimesh does, hash each rounded
    row to one int64 and sort (~10 ms at 125k vertices), and resolve only the vertices whose
    hashes collide, exactly (first occurrence kept, order kept), instead of trimesh's
    unique-rows pass over every row (~0.1 s). Non-finite or unreferenced vertices go the
    trimesh way. tests/test_decode.py checks the result against process=True.

    A face with two corners on one grid point becomes, merged, a segment (a, a, b): no area, and
    its edge (a, b) used three times, so the mesh would read as open and, to a component count,
    as one more piece. Those faces are dropped (`drop_collapsed_faces`): the surface is the same.
    """
    if not (len(verts) and np.isfinite(verts).all()):
        return drop_collapsed_faces(trimesh.Trimesh(vertices=verts, faces=faces, process=True))
    referenced = np.zeros(len(verts), dtype=bool)
    referenced[faces] = True
    if not referenced.all():
        return drop_collapsed_faces(trimesh.Trimesh(vertices=verts, faces=faces, process=True))
    rows = (verts * 10.0 ** trimesh.util.decimal_to_digits(trimesh.tol.merge)).round().astype(np.int64)
    keys = rows[:, 0] * np.int64(73856093) ^ rows[:, 1] * np.int64(19349663) ^ rows[:, 2] * np.int64(83492791)
    order = np.argsort(keys)
    same = keys[order[1:]] == keys[order[:-1]]
    if same.any():  # the colliding vertices, exactly: each maps to the first with the same rounded row
        cand = np.union1d(order[1:][same], order[:-1][same])  # sorted vertex indices
        _, first, inv = np.unique(rows[cand], axis=0, return_index=True, return_inverse=True)
        rep = np.arange(len(verts))
        rep[cand] = cand[first[inv.reshape(-1)]]
        keep = rep == np.arange(len(verts))
        verts, faces = verts[keep], (np.cumsum(keep) - 1)[rep][faces]
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=False)
    mesh.metadata["processed"] = True
    return drop_collapsed_faces(mesh)


def crop_to_surface(field: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(the field on `surface_box`, a C-contiguous float32 copy, never a view; the box's corner in voxels), or None."""
    field = np.asarray(field, dtype=np.float32)
    box = surface_box(field, level)
    if box is None:
        return None
    # always a copy: where the box is the whole grid, field[box] is the caller's (reused) buffer,
    # which `SpectralDecoder.meshes` overwrites with the next object while this one is meshed
    return np.array(field[box], order="C", copy=True), np.array([b.start for b in box], dtype=np.float64)


def mesh_from_crop(sub: np.ndarray, corner: np.ndarray, resolution: int, level: float) -> trimesh.Trimesh:
    """Marching cubes on a crop of an R³ field whose first voxel is `corner`, in [-0.5, 0.5]³."""
    R = resolution
    verts, faces, _, _ = marching_cubes(sub, level=level, spacing=(1.0 / R,) * 3, gradient_direction="descent")
    verts = verts + (corner / R + (0.5 / R - 0.5))
    return mesh_from_marching_cubes(verts, faces)


def field_to_mesh(field: np.ndarray, level: float, crop: bool = True) -> trimesh.Trimesh | None:
    """Iso-surface of an (R, R, R) field at `level`, outward normals, in [-0.5, 0.5]³.

    The field is below `level` inside (negative-inside convention). None if the level
    is never crossed. Marching cubes runs on `surface_box` only (crop=False: the whole
    grid); the mesh is the same (tests/test_decode.py), its vertices to float32 rounding
    of the voxel coordinate (marching cubes returns float32 vertices, ~1e-7 of the box at 256³).
    """
    field = np.asarray(field, dtype=np.float32)
    R = field.shape[0]
    if crop:
        cropped = crop_to_surface(field, level)
        return None if cropped is None else mesh_from_crop(*cropped, R, level)
    if not (field.min() < level < field.max()):
        return None
    return mesh_from_crop(field, np.zeros(3), R, level)


def coefficients_to_field(coeffs: np.ndarray, settings: dict, coeff_shape: tuple[int, int, int]) -> np.ndarray:
    """(m,) low-pass coefficients → limited field (R, R, R) (PyWavelets reference path)."""
    return idwt_lowpass(
        np.asarray(coeffs).reshape(coeff_shape), settings["resolution"], settings["wavelet"], settings["wavelet_mode"]
    )


def decode_coefficients(
    coeffs: np.ndarray, settings: dict, coeff_shape, progress: bool = False
) -> list[trimesh.Trimesh | None]:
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
        self.coeff_shape = tuple(artifact.coeff_shape)
        self.device = torch.device(device)
        V = artifact.basis(artifact.check_d(d))  # (m, d), memory-mapped
        # one copy, straight into the (d, m) layout (at R = 256, d = 512 that is 4.3 GB)
        self.Vt = torch.from_numpy(np.ascontiguousarray(np.asarray(V, dtype=np.float32).T)).to(self.device)
        self.level = surface_level(self.settings["limiter"])
        R = self.settings["resolution"]
        self.idwt = LowpassIDWT(R, self.settings["wavelet"], self.settings["wavelet_mode"], reuse=True)
        self._field = None  # (1, R, R, R), reused by `meshes`
        self._coeffs = None  # (batch, m), reused by `meshes`

    @torch.no_grad()
    def coefficients(self, alpha: np.ndarray | torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """(B, d) features → (B, m) low-pass coefficients α V_dᵀ, one float32 matmul (V_d read once).

        On a CPU through numpy's BLAS (OpenBLAS: 34 ms per object at R = 256, d = 512, batch 32,
        one core, against torch's 53 ms; docs/performance.md), on a GPU through torch.
        """
        a = torch.as_tensor(np.asarray(alpha) if not torch.is_tensor(alpha) else alpha, dtype=torch.float32)
        if a.ndim == 1:
            a = a[None]
        if self.device.type != "cpu":
            return torch.matmul(a.to(self.device), self.Vt, out=out)
        if out is None:
            out = torch.empty((len(a), self.Vt.shape[1]), dtype=torch.float32)
        np.matmul(np.ascontiguousarray(a.cpu().numpy()), self.Vt.numpy(), out=out.numpy())
        return out

    @torch.no_grad()
    def fields(self, alpha: np.ndarray | torch.Tensor) -> torch.Tensor:
        """(B, d) features → (B, R, R, R) float32 limited fields on the decoder's device."""
        C = self.coefficients(alpha)
        R = self.settings["resolution"]
        out = torch.empty((len(C), R, R, R), dtype=torch.float32, device=self.device)
        for b in range(len(C)):  # per object: the intermediates stay one object's size
            self.idwt(C[b].view(1, *self.coeff_shape), out=out[b : b + 1])
        return out

    def meshes(
        self, alpha: np.ndarray, batch_size: int = 32, progress: bool = False, overlap: bool = False
    ) -> list[trimesh.Trimesh | None]:
        """(B, d) features → meshes (None where the level is never crossed).

        α V_dᵀ per batch of `batch_size`, then per object the inverse DWT into one reused field
        and its surface box copied out. With `overlap` that part runs in a helper thread one
        object ahead, while this thread runs marching cubes (which holds the GIL; torch and
        numpy's reductions and copies release it). The meshes are the same either way; on our
        2-core VM the overlap is slower (0.384 against 0.327 s per object at 256³, batch 16:
        torch's two threads and marching cubes contend), so it is off by default.
        """
        alpha = np.atleast_2d(np.asarray(alpha))
        if not len(alpha):
            return []
        R, m = self.settings["resolution"], int(np.prod(self.coeff_shape))
        if self._field is None:
            self._field = torch.empty((1, R, R, R), dtype=torch.float32, device=self.device)
        rows = min(batch_size, len(alpha))
        if self._coeffs is None or len(self._coeffs) < rows:
            self._coeffs = torch.empty((rows, m), dtype=torch.float32, device=self.device)

        @torch.no_grad()
        def prepare(i: int):  # object i → its cropped field; one call at a time (shared buffers)
            a, b = divmod(i, batch_size)
            if b == 0:
                batch = alpha[a * batch_size : (a + 1) * batch_size]
                self.coefficients(batch, out=self._coeffs[: len(batch)])
            field = self.idwt(self._coeffs[b].view(1, *self.coeff_shape), out=self._field)
            return crop_to_surface(field[0].cpu().numpy(), self.level)

        out: list[trimesh.Trimesh | None] = []
        bar = tqdm(total=len(alpha), desc="decode", disable=not progress, unit="mesh")
        with ThreadPoolExecutor(1) if overlap else nullcontext() as pool:
            nxt = pool.submit(prepare, 0) if overlap else None
            for i in range(len(alpha)):
                if overlap:
                    cropped = nxt.result()
                    if i + 1 < len(alpha):
                        nxt = pool.submit(prepare, i + 1)
                else:
                    cropped = prepare(i)
                out.append(None if cropped is None else mesh_from_crop(*cropped, R, self.level))
                bar.update(1)
        bar.close()
        return out


def decode_features(
    alpha: np.ndarray,
    artifact: SpectralArtifact,
    progress: bool = True,
    device: str | torch.device = "cpu",
    batch_size: int = 32,
) -> list[trimesh.Trimesh | None]:
    """(B, d) spectral features (not normalised) → meshes in normalised coordinates."""
    alpha = np.atleast_2d(alpha)
    return SpectralDecoder(artifact, alpha.shape[1], device).meshes(alpha, batch_size=batch_size, progress=progress)
