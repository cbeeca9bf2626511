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
Rows are independent files, so many processes or machines can write one store.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from spodify.io import atomic_save_npy, atomic_write_json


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
        return self.row_path(key).exists()

    def write(self, key: str, row: np.ndarray, info: dict) -> None:
        """Store one row atomically (info first, the row last: the row's presence means valid)."""
        atomic_write_json(self.info_path(key), info)
        atomic_save_npy(self.row_path(key), np.ascontiguousarray(row, dtype=np.float32).reshape(-1))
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
