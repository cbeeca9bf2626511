"""The spectral artifact: the SVD of a coefficient store, on disk, no pickle anywhere.

Layout (a directory):
  features.npy          (n_fit, r) float64    α = U Σ of the basis-fitting shapes
  heldout_features.npy  (n_ho, r) float64     α = C V of shapes held out of the fit
  singular_values.npy   (r,) float64          descending
  basis.npy             (m, r) float32        V, orthonormal columns (memory-mapped on load)
  ids.json              {"fit": [...], "heldout": [...]}
  meta.json             encoder settings, coefficient shape, library versions, hashes
  content_hash.txt      written last: a directory without it is an interrupted write; the sha256
                        of every byte of the files above, checked on load
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from spodify.encoder.basis import SpectralBasis
from spodify.io import atomic_save_npy, atomic_write_json, atomic_write_text

ARTIFACT_FILES = ("features.npy", "heldout_features.npy", "singular_values.npy", "basis.npy", "ids.json", "meta.json")


HASH_CHUNK_BYTES = 1 << 22  # 4 MiB reads: the basis of a large artifact is hashed in constant memory


def artifact_content_hash(root: str | Path) -> str:
    """sha256 over every byte of every file in ARTIFACT_FILES (each file's name and size first), read in
    chunks; the first 16 hex digits. Changes whenever any byte of the features, the held-out features,
    the singular values, the basis, the ids or the settings changes."""
    root = Path(root)
    h = hashlib.sha256()
    buf = bytearray(HASH_CHUNK_BYTES)
    view = memoryview(buf)
    for name in ARTIFACT_FILES:
        path = root / name
        h.update(f"{name}\0{path.stat().st_size}\0".encode())
        with open(path, "rb", buffering=0) as f:
            while n := f.readinto(buf):
                h.update(view[:n])
    return h.hexdigest()[:16]


def legacy_artifact_content_hash(root: str | Path) -> str:
    """The hash artifacts were written with before `artifact_content_hash` covered every byte (the small
    files and a strided sample of the basis); only to recognise such an artifact on load."""
    root = Path(root)
    h = hashlib.sha256()
    for name in ("features.npy", "heldout_features.npy", "singular_values.npy", "ids.json", "meta.json"):
        h.update(name.encode())
        h.update((root / name).read_bytes())
    V = np.load(root / "basis.npy", mmap_mode="r")
    h.update(str(V.shape).encode())
    step = max(1, V.shape[0] // 4096)
    h.update(np.ascontiguousarray(V[::step]).tobytes())
    return h.hexdigest()[:16]


class ArtifactHashError(ValueError):
    """An artifact's files do not hash to the content hash recorded when it was written."""


def verify_artifact_hash(root: str | Path, recorded: str) -> None:
    """Raise ArtifactHashError naming `root` unless its files hash to `recorded` (an artifact written before
    full hashes, with `legacy_artifact_content_hash`, is accepted by that one)."""
    actual = artifact_content_hash(root)
    if actual == recorded or legacy_artifact_content_hash(root) == recorded:
        return
    raise ArtifactHashError(
        f"the spectral artifact at {root} is damaged or was changed after it was written: its files hash to {actual}, "
        f"but content_hash.txt records {recorded}. Delete the directory to rebuild it (a cached artifact) or restore it."
    )


@dataclass
class SpectralArtifact:
    """A spectral artifact loaded from disk. The basis stays memory-mapped."""

    root: Path
    features: np.ndarray
    heldout_features: np.ndarray
    singular_values: np.ndarray
    ids: list[str]
    heldout_ids: list[str]
    meta: dict
    _basis: np.ndarray | None = field(default=None, repr=False)

    @property
    def rank(self) -> int:
        return int(self.singular_values.shape[0])

    @property
    def coeff_shape(self) -> tuple[int, int, int]:
        return tuple(self.meta["coeff_shape"])  # type: ignore[return-value]

    @property
    def num_coefficients(self) -> int:
        return int(np.prod(self.coeff_shape))

    def basis(self, d: int | None = None) -> np.ndarray:
        """V[:, :d] as a read-only float32 memory map, shape (m, d)."""
        if self._basis is None:
            self._basis = np.load(self.root / "basis.npy", mmap_mode="r")
        d = self.rank if d is None else self.check_d(d)
        return self._basis[:, :d]

    def check_d(self, d: int) -> int:
        if not 1 <= int(d) <= self.rank:
            raise ValueError(
                f"d={d} is outside 1..{self.rank}: the artifact at {self.root} has rank {self.rank} "
                f"({len(self.ids)} shapes fitted, max_rank={self.meta.get('max_rank')})"
            )
        return int(d)

    @property
    def num_heldout(self) -> int:
        """Shapes held out of everything (validation, evaluation references): the first
        ``num_heldout`` of ``heldout_ids``; the rest are unselected shapes (projected, not fitted)."""
        return int(self.meta.get("num_heldout", len(self.heldout_ids)))

    @property
    def reference_ids(self) -> list[str]:
        """The held-out shapes only: what a generator is scored against."""
        return self.heldout_ids[: self.num_heldout]

    def training_rows(self, d: int, include_projected: bool = False) -> tuple[np.ndarray, list[str]]:
        """α (n, d) and ids of the shapes a model trains on: the basis's fit shapes, plus with
        ``include_projected`` the unselected shapes projected onto it (α = C V_d), never the held-out."""
        d = self.check_d(d)
        alpha, ids = self.features[:, :d], list(self.ids)
        if include_projected and len(self.heldout_ids) > self.num_heldout:
            alpha = np.concatenate([alpha, self.heldout_features[self.num_heldout :, :d]])
            ids += self.heldout_ids[self.num_heldout :]
        return alpha, ids

    @property
    def content_hash(self) -> str:
        return self.meta.get("content_hash") or artifact_content_hash(self.root)

    @classmethod
    def load(cls, root: str | Path, verify: bool = True) -> "SpectralArtifact":
        """The artifact at `root`; with `verify`, its files are first checked against content_hash.txt
        (every byte, `verify_artifact_hash`; ArtifactHashError names the directory)."""
        root = Path(root)
        missing = [n for n in ARTIFACT_FILES if not (root / n).exists()]
        if missing:
            raise FileNotFoundError(f"{root} is not a complete spectral artifact: missing {', '.join(missing)}")
        ids = json.loads((root / "ids.json").read_text())
        meta = json.loads((root / "meta.json").read_text())
        hash_file = root / "content_hash.txt"
        if hash_file.exists():
            meta["content_hash"] = hash_file.read_text().strip()
            if verify:
                verify_artifact_hash(root, meta["content_hash"])
        return cls(
            root=root,
            features=np.load(root / "features.npy"),
            heldout_features=np.load(root / "heldout_features.npy"),
            singular_values=np.load(root / "singular_values.npy"),
            ids=list(ids["fit"]),
            heldout_ids=list(ids["heldout"]),
            meta=meta,
        )


def save_artifact(
    root: str | Path,
    basis: SpectralBasis,
    ids: Sequence[str],
    meta: dict,
    heldout_features: np.ndarray | None = None,
    heldout_ids: Sequence[str] = (),
) -> SpectralArtifact:
    """Write an artifact directory. The basis may already live at root/basis.npy (memmap).

    Files are written atomically one by one and `content_hash.txt` last, so a
    directory without it is an interrupted write and is never loaded as valid.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    (root / "content_hash.txt").unlink(missing_ok=True)
    r = basis.singular_values.shape[0]
    if heldout_features is None:
        heldout_features = np.zeros((0, r))
    basis_path = root / "basis.npy"
    on_disk = isinstance(basis.basis, np.memmap) and Path(basis.basis.filename).resolve() == basis_path.resolve()
    if not on_disk:
        atomic_save_npy(basis_path, np.asarray(basis.basis, dtype=np.float32))
    atomic_save_npy(root / "features.npy", np.asarray(basis.features, dtype=np.float64))
    atomic_save_npy(root / "heldout_features.npy", np.asarray(heldout_features, dtype=np.float64))
    atomic_save_npy(root / "singular_values.npy", np.asarray(basis.singular_values, dtype=np.float64))
    atomic_write_json(root / "ids.json", {"fit": list(ids), "heldout": list(heldout_ids)})
    atomic_write_json(root / "meta.json", meta)
    digest = artifact_content_hash(root)
    atomic_write_text(root / "content_hash.txt", digest)  # concurrent builders: a temporary name each
    return SpectralArtifact.load(root, verify=False)  # hashed just now


def artifact_is_complete(root: str | Path) -> bool:
    root = Path(root)
    return (root / "content_hash.txt").exists() and all((root / n).exists() for n in ARTIFACT_FILES)


def remove_artifact(root: str | Path) -> None:
    shutil.rmtree(root, ignore_errors=True)
