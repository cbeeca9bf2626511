"""Files that are whole or absent: every writer in spodify goes through here.

Each writer fills a temporary file in the destination's folder, fsyncs it and renames it
into place (`os.replace`, atomic on POSIX; the folder is fsynced after), so a killed process never leaves a file that
reads as valid, and concurrent writers of the same path each use their own
temporary name. The temporary file is removed if writing fails.

  atomic_path(path, suffix)     context manager: a temporary path that becomes `path` on success
  atomic_write_text(path, text)
  atomic_write_bytes(path, data)
  atomic_write_json(path, obj)  strict JSON by default (non-finite floats written as strings)
  atomic_save_npy(path, array)
  read_json(path, default)      a JSON file, or `default` when it is missing or unreadable
  json_safe(obj)                non-finite floats (S_max = inf) as strings, tuples as lists
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = ["atomic_path", "atomic_write_text", "atomic_write_bytes", "atomic_write_json", "atomic_save_npy", "read_json", "json_safe"]


def _umask() -> int:
    """The process' umask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync(path: str | Path) -> None:
    """Flush a file's (or a directory's entries') data to disk; a filesystem that cannot fsync a directory is let be."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some filesystems refuse fsync on a directory
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a fresh temporary path beside `path`; on a clean exit rename it onto `path`.

    `suffix` is the temporary name's ending: writers that infer a format from it (np.save,
    trimesh's export, matplotlib) need the real one (".npy", ".obj", ".png").
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        if os.path.exists(tmp):
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a plain open() would honour the umask
            _fsync(tmp)  # the data on disk before the name points at it: a crash never leaves a renamed, empty file
        os.replace(tmp, path)
        _fsync(path.parent)  # the rename itself
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """`data` to `path`; the temporary name keeps path's suffix."""
    path = Path(path)
    with atomic_path(path, path.suffix or ".tmp") as tmp:
        tmp.write_bytes(data)
    return path


def json_safe(obj: Any) -> Any:
    """A copy of `obj` that strict JSON accepts: non-finite floats become strings ("inf")."""
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def atomic_write_json(path: str | Path, obj: object, sort_keys: bool = True, strict: bool = False) -> Path:
    """Write JSON (indent 2) to `path` through a temporary file and a rename.

    strict: non-finite floats are written as strings (`json_safe`) instead of JSON's
    non-standard NaN/Infinity tokens.
    """
    text = json.dumps(json_safe(obj) if strict else obj, indent=2, sort_keys=sort_keys, allow_nan=not strict)
    return atomic_write_text(path, text)


def atomic_save_npy(path: str | Path, array: np.ndarray) -> Path:
    """np.save to `path` through a temporary file and a rename."""
    with atomic_path(path, ".npy") as tmp:
        np.save(tmp, array)
    return Path(path)


def read_json(path: str | Path, default: Any = None) -> Any:
    """The parsed JSON file at `path`, or `default` if it is missing or not valid JSON."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return default
