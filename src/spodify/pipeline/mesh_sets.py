"""Mesh sets that are read or decoded on demand, a chunk at a time.

At 256³ one decoded chair is ~200 000 faces (~10 MB as a trimesh), so the 500 samples of
an evaluation, or an oracle decoded from 500 training rows, are several GB together, and
the per-mesh work on them (components, surface sampling) used to run on all of them held
at once (the paper setting's evaluation was OOM-killed at 23.7 GB). A `LazyMeshes` is a
`Sequence` of meshes that holds none: iterating makes them `chunk` at a time, indexing
makes one; `evaluate_sets` reads each mesh once for its quality and its cloud, and the
pictures read the few they show again.

  mesh_files(folder, names)              meshes saved by generate.py (None where a name is None)
  decoded_meshes(alpha, artifact, ...)   α rows decoded through the artifact's basis, a batch at a time
  LazyMeshes.concat([...])               one set after another (the mixture of a conditional run)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Optional, overload

import numpy as np
import trimesh

__all__ = ["LazyMeshes", "mesh_files", "decoded_meshes", "shared_decoder"]

Mesh = Optional[trimesh.Trimesh]


class LazyMeshes(Sequence):
    """n meshes made by make(a, b) -> the meshes a..b-1 (a list of b - a, None allowed).

    Iteration calls make chunk by chunk and keeps nothing; `s[i]` and `s[a:b]` call it for what
    they ask. The meshes are the same whichever way they are read, as long as `make` is a pure
    function of the indices (decoding, loading a file)."""

    def __init__(self, n: int, make: Callable[[int, int], list[Mesh]], chunk: int = 1):
        if n < 0 or chunk < 1:
            raise ValueError(f"LazyMeshes needs n >= 0 and chunk >= 1 (got n={n}, chunk={chunk})")
        self._n, self._make, self.chunk = int(n), make, int(chunk)

    def __len__(self) -> int:
        return self._n

    @overload
    def __getitem__(self, i: int) -> Mesh: ...
    @overload
    def __getitem__(self, i: slice) -> list[Mesh]: ...

    def __getitem__(self, i):
        if isinstance(i, slice):
            idx = range(*i.indices(self._n))
            if idx.step == 1:
                return self._made(idx.start, idx.stop) if len(idx) else []
            return [self[j] for j in idx]
        j = int(i) + self._n if int(i) < 0 else int(i)
        if not 0 <= j < self._n:
            raise IndexError(f"mesh {i} of a set of {self._n}")
        return self._made(j, j + 1)[0]

    def __iter__(self) -> Iterator[Mesh]:
        for a in range(0, self._n, self.chunk):
            yield from self._made(a, min(a + self.chunk, self._n))

    def _made(self, a: int, b: int) -> list[Mesh]:
        got = list(self._make(a, b))
        if len(got) != b - a:
            raise RuntimeError(f"a mesh set made {len(got)} meshes for rows {a}..{b - 1}")
        return got

    @staticmethod
    def concat(parts: Sequence[Sequence[Mesh]]) -> "LazyMeshes":
        """The sets one after another, each still read on demand."""
        parts = list(parts)
        starts = np.cumsum([0] + [len(p) for p in parts])

        def make(a: int, b: int) -> list[Mesh]:
            out: list[Mesh] = []
            for k, part in enumerate(parts):
                lo, hi = max(a, starts[k]), min(b, starts[k + 1])
                if lo < hi:
                    out += list(part[int(lo - starts[k]) : int(hi - starts[k])])
            return out

        return LazyMeshes(int(starts[-1]), make, chunk=max([getattr(p, "chunk", 1) for p in parts] or [1]))


def mesh_files(folder: str | Path, names: Sequence[Optional[str]]) -> LazyMeshes:
    """The meshes folder/name, loaded when read (None where a name is None: a sample that decoded to nothing)."""
    folder, names = Path(folder), list(names)

    def make(a: int, b: int) -> list[Mesh]:
        return [trimesh.load(folder / f, force="mesh", process=False) if f else None for f in names[a:b]]

    return LazyMeshes(len(names), make)


def decoded_meshes(alpha: np.ndarray, artifact, batch_size: int = 32, device: str = "cpu") -> LazyMeshes:
    """(n, d) spectral features (not normalised) decoded through the artifact's basis when read,
    `batch_size` rows at a time (the meshes of `spodify.encoder.decode.decode_features`).

    The sets of one process share their decoder (`shared_decoder`): its V_d copy is 4.3 GB at
    R = 256, d = 512, and the oracle's and the Gaussian's sets would otherwise hold one each."""
    alpha = np.atleast_2d(np.asarray(alpha))

    def make(a: int, b: int) -> list[Mesh]:
        return shared_decoder(artifact, alpha.shape[1], device).meshes(alpha[a:b], batch_size=batch_size)

    return LazyMeshes(len(alpha), make, chunk=batch_size)


_DECODER: dict[tuple, object] = {}  # at most one: the last (artifact, d, device) decoded through


def shared_decoder(artifact, d: int, device: str = "cpu"):
    """The process's `SpectralDecoder` for (artifact, d, device), made on first use; asking for another
    drops the one held first, so one V_d copy is alive at a time."""
    from spodify.encoder.decode import SpectralDecoder

    key = (str(artifact.root), artifact.content_hash, int(d), str(device))
    if key not in _DECODER:
        _DECODER.clear()
        _DECODER[key] = SpectralDecoder(artifact, int(d), device)
    return _DECODER[key]
