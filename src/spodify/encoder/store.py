"""The coefficient store: one row (flattened low-pass block) per mesh, on disk.

Layout under `root` (one store per set of encoder settings):
  settings.json                 the encoder settings every row was made with
  rows/<kk>/<key>.npy           float32 (m,) row, memory-mapped on read
  rows/<kk>/<key>.json          what made it: source id, transform, seconds
  failures/<key>.json           a source that cannot be encoded, with the reason

`key` = sha256(settings, source fingerprint): a changed file or a changed setting
gives a new key, so stale rows are never reused. Each file is written to a temporary
name and renamed into place (atomic on POSIX), and the .npy goes last, so a killed
writer never leaves a row that reads as valid; a re-run computes only missing keys.
Rows are independent files, so many processes or machines can write one store; the two
renames of one row happen under the store's file lock (`.write.lock`), so a row's .json
and .npy always come from the same writer. The .json records the .npy's size and sha256,
and a row counts as present only when its file matches them (`row_problem`): a truncated or
damaged row is computed again, not read. A writer killed mid-row leaves its temporary
(`rows/<kk>/.<key>.npy.*`) behind; `sweep_temporaries` removes those under the same lock (no
writer can be mid-row while it is held), and every encode starts with it.

Rows outside the basis (`encoder.store_projected=alpha`, docs/encoder.md "Storage") are kept as
their projection α = C V only, r float64 numbers instead of m float32:
  alpha/<kk>/<row key>-<basis id>.npy    float64 (r,): α of the row `row key` on the basis `basis id`
  alpha/<kk>/<row key>-<basis id>.json   source id, transform, seconds, ‖C‖² (the diagnostics' held-out
                                         error needs it), the basis' sha256, size and sha256 of the .npy
`basis id` is the first 16 hex digits of the basis file's sha256 (`basis_digest`), so a refit that
gives another basis (another fit set, another max_rank) never reuses an α of the old one, and the row
key in the name (settings + source content) means a changed shape never does either. Written as rows
are (temporary name and rename, info first and the .npy last, under the write lock; checked against
the recorded size and sha256 on read), and swept by `sweep_temporaries` with them.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from filelock import FileLock

from spodify.io import atomic_path, atomic_write_json

_CHUNK = 1 << 22


def file_sha256(path: str | Path) -> str:
    """sha256 (hex) of a file's bytes, read in 4 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb", buffering=0) as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def settings_hash(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()


class CoefficientStore:
    """Rows of low-pass coefficients keyed by (encoder settings, source fingerprint)."""

    def __init__(self, root: str | Path, settings: dict) -> None:
        self.root = Path(root)
        self.settings = dict(settings)
        self.settings_digest = settings_hash(self.settings)
        meta = self.root / "settings.json"
        if meta.exists():
            stored = json.loads(meta.read_text())
            if settings_hash(stored) != self.settings_digest:
                raise ValueError(f"store {self.root} was made with other encoder settings: {stored} != {self.settings}")
        else:
            atomic_write_json(meta, self.settings)

    # keys and paths
    def key(self, fingerprint: str) -> str:
        return hashlib.sha256(f"{self.settings_digest}:{fingerprint}".encode()).hexdigest()[:32]

    def row_path(self, key: str) -> Path:
        return self.root / "rows" / key[:2] / f"{key}.npy"

    def info_path(self, key: str) -> Path:
        return self.root / "rows" / key[:2] / f"{key}.json"

    def failure_path(self, key: str) -> Path:
        return self.root / "failures" / f"{key}.json"

    # rows
    def has(self, key: str) -> bool:
        """A whole, undamaged row is stored under `key` (`row_problem` finds nothing wrong)."""
        return self.row_problem(key) is None

    def row_problem(self, key: str) -> str | None:
        """Why the row of `key` cannot be used (missing, no record, wrong size or checksum), or None."""
        return _file_problem(self.row_path(key), self.info_path(key))

    def write(self, key: str, row: np.ndarray, info: dict) -> None:
        """Store one row atomically (info first, the row last: the row's presence means written),
        with the row file's size and sha256 in its info, under the store's write lock."""
        self._write_npy(self.row_path(key), self.info_path(key), np.asarray(row, dtype=np.float32).reshape(-1), info)
        self.failure_path(key).unlink(missing_ok=True)

    def _write_npy(self, path: Path, info_path: Path, array: np.ndarray, info: dict) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with FileLock(self.root / ".write.lock"):
            with atomic_path(path, ".npy") as tmp:
                np.save(tmp, np.ascontiguousarray(array))
                record = dict(info, row_bytes=tmp.stat().st_size, row_sha256=file_sha256(tmp))
                atomic_write_json(info_path, record)

    def sweep_temporaries(self) -> int:
        """Remove the temporaries of killed writers under `rows/` and `alpha/` (held lock: none is live); return how many."""
        folders = [self.root / name for name in ("rows", "alpha") if (self.root / name).is_dir()]
        if not folders:
            return 0
        removed = 0
        with FileLock(self.root / ".write.lock"):
            for folder in folders:
                for tmp in folder.glob("*/.*"):
                    tmp.unlink(missing_ok=True)
                    removed += 1
        return removed

    def load(self, key: str, mmap: bool = True) -> np.ndarray:
        return np.load(self.row_path(key), mmap_mode="r" if mmap else None)

    def info(self, key: str) -> dict:
        return json.loads(self.info_path(key).read_text())

    # failures
    def write_failure(self, key: str, record: dict) -> None:
        atomic_write_json(self.failure_path(key), record)

    def failure(self, key: str) -> dict | None:
        p = self.failure_path(key)
        return json.loads(p.read_text()) if p.exists() else None

    # α rows: the projection α = C V of a row outside the basis, kept instead of the row
    @staticmethod
    def alpha_key(row_key: str, basis_id: str) -> str:
        """The key of the α of row `row_key` on the basis `basis_id` (`basis_digest`; its first 16 hex digits)."""
        return f"{row_key}-{basis_id[:16]}"

    def alpha_path(self, akey: str) -> Path:
        return self.root / "alpha" / akey[:2] / f"{akey}.npy"

    def alpha_info_path(self, akey: str) -> Path:
        return self.root / "alpha" / akey[:2] / f"{akey}.json"

    def alpha_problem(self, akey: str) -> str | None:
        """Why the α of `akey` cannot be used (missing, no record, wrong size or checksum), or None."""
        return _file_problem(self.alpha_path(akey), self.alpha_info_path(akey))

    def has_alpha(self, akey: str) -> bool:
        return self.alpha_problem(akey) is None

    def write_alpha(self, akey: str, alpha: np.ndarray, info: dict) -> None:
        """Store the α (float64 (r,)) of one row atomically, as `write` stores a row; clears the row's failure."""
        self._write_npy(
            self.alpha_path(akey), self.alpha_info_path(akey), np.asarray(alpha, dtype=np.float64).reshape(-1), info
        )
        self.failure_path(akey.split("-", 1)[0]).unlink(missing_ok=True)

    def load_alpha(self, akey: str) -> np.ndarray:
        return np.load(self.alpha_path(akey))

    def alpha_info(self, akey: str) -> dict:
        return json.loads(self.alpha_info_path(akey).read_text())

    def alpha_bases(self, row_key: str) -> list[str]:
        """The basis ids (16 hex digits) an α of row `row_key` is stored for (whole files only)."""
        folder = self.root / "alpha" / row_key[:2]
        if not folder.is_dir():
            return []
        return sorted(p.stem.split("-", 1)[1] for p in folder.glob(f"{row_key}-*.npy") if not p.name.startswith("."))

    def disk_usage(self) -> dict[str, dict[str, int]]:
        """{"rows" | "alpha": {"files", "npy_bytes", "json_bytes"}}: what the full rows and the α rows take on disk."""
        out = {}
        for name in ("rows", "alpha"):
            npy = [p for p in (self.root / name).glob("*/*.npy") if not p.name.startswith(".")]
            js = [p for p in (self.root / name).glob("*/*.json") if not p.name.startswith(".")]
            out[name] = {
                "files": len(npy),
                "npy_bytes": sum(p.stat().st_size for p in npy),
                "json_bytes": sum(p.stat().st_size for p in js),
            }
        return out

    # the matrix X (rows = keys)
    def matrix(self, keys: Sequence[str]) -> "StoreMatrix":
        return StoreMatrix(self, list(keys))


def basis_digest(basis_path: str | Path) -> str:
    """The identity of a basis: the sha256 (hex) of its .npy file (header: shape and dtype; every value)."""
    return file_sha256(basis_path)


def _file_problem(path: Path, info_path: Path) -> str | None:
    """Why the .npy at `path` (a row or an α) with its record at `info_path` cannot be used, or None."""
    if not path.exists():
        return "missing"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, ValueError) as exc:
        return f"{info_path} unreadable ({exc})"
    size = path.stat().st_size
    if "row_bytes" in info:
        if size != int(info["row_bytes"]):
            return f"{path} has {size} bytes, {info['row_bytes']} were written"
        if file_sha256(path) != info.get("row_sha256"):
            return f"{path} does not match the sha256 recorded when it was written"
        return None
    try:  # a row written before sizes and checksums were recorded: its .npy header must match its size
        row = np.load(path, mmap_mode="r")
    except (OSError, ValueError) as exc:
        return f"{path} unreadable ({exc})"
    if row.offset + row.nbytes != size:
        return f"{path} has {size} bytes, its header says {row.offset + row.nbytes}"
    return None


class StoreMatrix:
    """X (n × m) as a view over the row files; read column blocks or row blocks.

    Column blocks are read with positioned reads (os.pread), not through memory maps,
    so streaming a store larger than RAM (1000 rows at R = 256 are 8.8 GB) never leaves
    it resident in this process."""

    def __init__(self, store: CoefficientStore, keys: list[str]) -> None:
        if not keys:
            raise ValueError("no rows: every shape failed to encode or none were given")
        self.keys = keys
        self._rows = [store.load(k) for k in keys]
        self.shape = (len(keys), int(self._rows[0].shape[0]))
        self._files = [(str(store.row_path(k)), int(r.offset), r.dtype) for k, r in zip(keys, self._rows)]

    def columns(self, start: int, stop: int) -> np.ndarray:
        """X[:, start:stop] as float32 (n, stop − start)."""
        out = np.empty((len(self._files), stop - start), dtype=np.float32)
        for i, (path, offset, dtype) in enumerate(self._files):
            fd = os.open(path, os.O_RDONLY)
            try:
                size = (stop - start) * dtype.itemsize
                buf = os.pread(fd, size, offset + start * dtype.itemsize)
            finally:
                os.close(fd)
            if len(buf) != size:
                raise ValueError(f"{path}: truncated coefficient row ({len(buf)} of {size} bytes at column {start})")
            out[i] = np.frombuffer(buf, dtype=dtype)
        return out

    def rows(self, start: int, stop: int) -> np.ndarray:
        return np.stack([np.asarray(r) for r in self._rows[start:stop]])

    def squared_norms(self) -> np.ndarray:
        return np.array([float(np.dot(r.astype(np.float64), r.astype(np.float64))) for r in self._rows])
