"""The spectral artifact: the SVD of a coefficient store, on disk, no pickle anywhere.

Rows come in four named splits (docs/encoder.md, "Splits"):

  fit         the shapes the basis is fitted on: α = U Σ (trained on)
  projected   shapes encoded and projected onto the basis, α = C V (trained on with
              train_rows=all; never in the basis)
  validation  references for choosing settings and for training previews: α = C V,
              in neither the basis nor training
  test        references for the reported tables, scored once per configuration: α = C V,
              in neither the basis nor training

Layout (a directory):
  features.npy             (n_fit, r) float64   α of the fit split
  projected_features.npy   (n_proj, r) float64  α of the projected split
  validation_features.npy  (n_val, r) float64   α of the validation split
  test_features.npy        (n_test, r) float64  α of the test split
  singular_values.npy      (r,) float64         descending
  basis.npy                (m, r) float32       V, orthonormal columns (memory-mapped on load)
  ids.json                 {"fit": [...], "projected": [...], "validation": [...], "test": [...]}
  meta.json                encoder settings, coefficient shape, library versions, hashes; the category
                           names ("categories") and each row's label per split ("labels": {split: [k]},
                           k indexes categories). An artifact written before labels has one implicit
                           category (`SpectralArtifact.categories`: its family or data name), every label 0;
                           how the store keeps the rows ("store_projected": full | alpha; with alpha also
                           "basis_sha256", each split's "alpha_keys" and "storage"; docs/encoder.md, "Storage").
                           The files and their meaning are the same in both modes
  content_hash.txt         written last: a directory without it is an interrupted write; the sha256
                           of every byte of the files above, checked on load
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from spodify.encoder.basis import SpectralBasis
from spodify.io import atomic_save_npy, atomic_write_json, atomic_write_text

SPLITS = ("fit", "projected", "validation", "test")
"""The artifact's row splits, in the order their rows are listed."""
REFERENCE_SPLITS = ("validation", "test")
"""The splits a generator may be scored against: in neither the basis nor training
(spodify.config.EVALUATE_SPLITS names the same two for evaluate.py's `split`; test is its default)."""
SPLIT_FILES = {
    "fit": "features.npy",
    "projected": "projected_features.npy",
    "validation": "validation_features.npy",
    "test": "test_features.npy",
}
ARTIFACT_FILES = (*SPLIT_FILES.values(), "singular_values.npy", "basis.npy", "ids.json", "meta.json")


class ArtifactFormatError(ValueError):
    """An artifact directory written in a layout this version does not read."""


HASH_CHUNK_BYTES = 1 << 22  # 4 MiB reads: the basis of a large artifact is hashed in constant memory


def artifact_content_hash(root: str | Path) -> str:
    """sha256 over every byte of every file in ARTIFACT_FILES (each file's name and size first), read in
    chunks; the first 16 hex digits. Changes whenever any byte of any split's features,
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
    for name in ARTIFACT_FILES:
        if name == "basis.npy":
            continue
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
    """A spectral artifact loaded from disk. The basis stays memory-mapped.

    ``features`` / ``ids`` are the fit split (α = U Σ); the other splits' α (projected
    onto the basis, α = C V) and ids are in ``split_features`` / ``split_ids_`` and read
    through :meth:`rows` and :meth:`split_ids`.
    """

    root: Path
    features: np.ndarray
    singular_values: np.ndarray
    ids: list[str]
    meta: dict
    split_features: dict[str, np.ndarray] = field(default_factory=dict)
    split_ids_: dict[str, list[str]] = field(default_factory=dict)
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

    @staticmethod
    def _check_split(split: str) -> str:
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; the artifact's splits are {', '.join(SPLITS)}")
        return split

    def split_ids(self, split: str) -> list[str]:
        """The ids of one split (fit, projected, validation, test), in row order."""
        if self._check_split(split) == "fit":
            return list(self.ids)
        return list(self.split_ids_.get(split, []))

    def rows(self, split: str, d: int | None = None) -> tuple[np.ndarray, list[str]]:
        """α (n, d) and ids of one split; d=None: every column (the rank)."""
        d = self.rank if d is None else self.check_d(d)
        if self._check_split(split) == "fit":
            return self.features[:, :d], list(self.ids)
        alpha = self.split_features.get(split, np.zeros((0, self.rank)))
        return alpha[:, :d], self.split_ids(split)

    def training_rows(self, d: int, include_projected: bool = False) -> tuple[np.ndarray, list[str]]:
        """α (n, d) and ids of the shapes a model trains on: the fit split, plus with
        ``include_projected`` the projected split (α = C V_d); never a validation or test row."""
        alpha, ids = self.rows("fit", d)
        if include_projected:
            p_alpha, p_ids = self.rows("projected", d)
            if len(p_ids):
                alpha, ids = np.concatenate([alpha, p_alpha]), ids + p_ids
        return alpha, ids

    def num_rows(self, split: str) -> int:
        return len(self.split_ids(split))

    # ----------------------------------------------------------------- category labels

    @property
    def categories(self) -> list[str]:
        """The category names in label order; an artifact without labels has one implicit category
        (its procedural family, else its data name)."""
        cats = self.meta.get("categories")
        if cats:
            return list(cats)
        data = self.meta.get("data") or {}
        return [
            str(
                data.get("family")
                if data.get("source", "procedural") == "procedural" and data.get("family")
                else data.get("name", "all")
            )
        ]

    @property
    def num_categories(self) -> int:
        return len(self.categories)

    def labels(self, split: str) -> np.ndarray:
        """The category label (int64, an index into `categories`) of every row of one split, in row order."""
        n = self.num_rows(self._check_split(split))
        stored = (self.meta.get("labels") or {}).get(split)
        if stored is None:
            return np.zeros(n, dtype=np.int64)
        out = np.asarray(stored, dtype=np.int64)
        if out.shape != (n,):
            raise ValueError(f"{self.root}: meta.json has {out.shape[0]} labels for the {n} rows of the {split} split")
        return out

    def training_labels(self, include_projected: bool = False) -> np.ndarray:
        """The labels of `training_rows(d, include_projected)`'s rows, in the same order."""
        out = self.labels("fit")
        if include_projected and self.num_rows("projected"):
            out = np.concatenate([out, self.labels("projected")])
        return out

    def category_index(self, name_or_index: str | int) -> int:
        """The label of a category given by name or by index (a string of digits counts as an index
        only when no category has that name)."""
        cats = self.categories
        return category_index(cats, name_or_index)

    @property
    def content_hash(self) -> str:
        return self.meta.get("content_hash") or artifact_content_hash(self.root)

    @classmethod
    def load(cls, root: str | Path, verify: bool = True) -> "SpectralArtifact":
        """The artifact at `root`; with `verify`, its files are first checked against content_hash.txt
        (every byte, `verify_artifact_hash`; ArtifactHashError names the directory)."""
        root = Path(root)
        if (root / "heldout_features.npy").exists() and not (root / "test_features.npy").exists():
            raise ArtifactFormatError(
                f"{root} is a spectral artifact from before the named splits (fit / projected / validation / "
                f"test; it has one heldout_features.npy): rebuild it (delete the directory and rerun, or let "
                f"train.py build a new one from the same data and encoder settings)"
            )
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
        other = [s for s in SPLITS if s != "fit"]
        return cls(
            root=root,
            features=np.load(root / SPLIT_FILES["fit"]),
            singular_values=np.load(root / "singular_values.npy"),
            ids=list(ids["fit"]),
            meta=meta,
            split_features={s: np.load(root / SPLIT_FILES[s]) for s in other},
            split_ids_={s: list(ids.get(s, [])) for s in other},
        )


def category_index(categories: Sequence[str], name_or_index: str | int) -> int:
    """The label of a category in `categories` by name or index; ValueError naming the choices."""
    cats = list(categories)
    key = str(name_or_index)
    if key in cats:
        return cats.index(key)
    if key.lstrip("-").isdigit() and -len(cats) <= int(key) < len(cats):
        return int(key) % len(cats)
    raise ValueError(
        f"unknown category {name_or_index!r}; the categories are {', '.join(cats)} (or their indices 0..{len(cats) - 1})"
    )


def save_artifact(
    root: str | Path,
    basis: SpectralBasis,
    ids: Sequence[str],
    meta: dict,
    splits: Mapping[str, tuple[np.ndarray, Sequence[str]]] | None = None,
) -> SpectralArtifact:
    """Write an artifact directory. The basis may already live at root/basis.npy (memmap).

    ids: the fit split's ids (rows of ``basis.features``); splits: ``{"projected" |
    "validation" | "test": (α (n, r), ids)}`` for the rows projected onto the basis
    (a missing split is written empty). Files are written atomically one by one and
    `content_hash.txt` last, so a directory without it is an interrupted write and is
    never loaded as valid.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    (root / "content_hash.txt").unlink(missing_ok=True)
    r = basis.singular_values.shape[0]
    splits = dict(splits or {})
    unknown = sorted(set(splits) - set(SPLITS[1:]))
    if unknown:
        raise ValueError(f"save_artifact: unknown splits {unknown}; the projected splits are {', '.join(SPLITS[1:])}")
    basis_path = root / "basis.npy"
    on_disk = isinstance(basis.basis, np.memmap) and Path(basis.basis.filename).resolve() == basis_path.resolve()
    if not on_disk:
        atomic_save_npy(basis_path, np.asarray(basis.basis, dtype=np.float32))
    atomic_save_npy(root / SPLIT_FILES["fit"], np.asarray(basis.features, dtype=np.float64))
    id_lists: dict[str, list[str]] = {"fit": list(ids)}
    for split in SPLITS[1:]:
        alpha, split_ids = splits.get(split, (np.zeros((0, r)), []))
        alpha = np.asarray(alpha, dtype=np.float64).reshape(-1, r)
        if len(alpha) != len(split_ids):
            raise ValueError(f"save_artifact: split {split} has {len(alpha)} rows of α but {len(split_ids)} ids")
        atomic_save_npy(root / SPLIT_FILES[split], alpha)
        id_lists[split] = list(split_ids)
    seen: dict[str, str] = {}
    for split, lst in id_lists.items():
        for i in lst:
            if i in seen:
                raise ValueError(f"save_artifact: shape {i!r} is in both the {seen[i]} and the {split} split")
            seen[i] = split
    atomic_save_npy(root / "singular_values.npy", np.asarray(basis.singular_values, dtype=np.float64))
    atomic_write_json(root / "ids.json", id_lists)
    atomic_write_json(root / "meta.json", meta)
    digest = artifact_content_hash(root)
    atomic_write_text(root / "content_hash.txt", digest)  # concurrent builders: a temporary name each
    return SpectralArtifact.load(root, verify=False)  # hashed just now


def artifact_is_complete(root: str | Path) -> bool:
    root = Path(root)
    return (root / "content_hash.txt").exists() and all((root / n).exists() for n in ARTIFACT_FILES)


def remove_artifact(root: str | Path) -> None:
    shutil.rmtree(root, ignore_errors=True)
