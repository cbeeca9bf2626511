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
damaged row is computed again, not read.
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
        path = self.row_path(key)
        if not path.exists():
            return "missing"
        try:
            info = self.info(key)
        except (OSError, ValueError) as exc:
            return f"{self.info_path(key)} unreadable ({exc})"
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

    def write(self, key: str, row: np.ndarray, info: dict) -> None:
        """Store one row atomically (info first, the row last: the row's presence means written),
        with the row file's size and sha256 in its info, under the store's write lock."""
        row_path = self.row_path(key)
        row_path.parent.mkdir(parents=True, exist_ok=True)
        with FileLock(self.root / ".write.lock"):
            with atomic_path(row_path, ".npy") as tmp:
                np.save(tmp, np.ascontiguousarray(row, dtype=np.float32).reshape(-1))
                record = dict(info, row_bytes=tmp.stat().st_size, row_sha256=file_sha256(tmp))
                atomic_write_json(self.info_path(key), record)
            self.failure_path(key).unlink(missing_ok=True)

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

    # the matrix X (rows = keys)
    def matrix(self, keys: Sequence[str]) -> "StoreMatrix":
        return StoreMatrix(self, list(keys))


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
