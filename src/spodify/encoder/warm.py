"""Compile the encoder's numba kernels once per install: ``python -m spodify.encoder.warm``.

Every kernel of `spodify.encoder.sdf_kernels` is compiled with ``cache=True``: numba writes the
machine code next to the source (``__pycache__``), or, where that folder is not writable, into
its user-wide cache (``~/.cache/numba``, or ``$NUMBA_CACHE_DIR``), and every later process loads
it instead of compiling. Compiling all of them takes ~30–120 s of one core (more under load);
loading them from the cache well under a second. Run this once after installing (or after
changing a kernel) so that no encoder worker process ever compiles: it runs the fast SDF on small
meshes that take every path — closed and open meshes, holes (the cap groups) and long loops (the
cap tree, the fast winding number's flags and exact cells), the serial kernels (forked workers, one thread) and the threaded ones — and prints
the time each took. A second run shows the cached cost.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def _meshes():
    import trimesh

    sphere = trimesh.creation.icosphere(2, radius=0.35)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    holes = f[np.arange(len(f)) % 7 != 0]  # many small holes: the cap groups
    cap = f[v[f].mean(1)[:, 2] < 0.2]  # one long boundary loop: the cap tree
    return {"closed": (v, f), "holes": (v, holes), "open shell": (v, cap)}


def warm(verbose: bool = True) -> float:
    """Compile (or load) every kernel the encoder uses; returns the seconds it took."""
    t0 = time.perf_counter()
    from spodify.encoder import sdf as S

    for name, (v, f) in _meshes().items():
        # the serial kernels (64: the far field's last level too), then the threaded ones
        for workers, R in ((1, 24), (1, 64), (2, 128)):
            t = time.perf_counter()
            S.sdf_grid(v, f, R, workers=workers)
            if name != "closed":
                for method in ("groups", "tree", "fwn"):
                    saved = S._CAPS_METHOD
                    S._CAPS_METHOD = method
                    try:
                        S.inside_grid(v, f, R, workers=workers)
                        S.inside_grid(v, f, R, workers=workers, sign="abs")
                    finally:
                        S._CAPS_METHOD = saved
            if verbose:
                print(f"  {name:10s} R={R:3d} threads={workers}: {time.perf_counter() - t:6.2f} s", flush=True)
    total = time.perf_counter() - t0
    if verbose:
        print(f"encoder kernels ready in {total:.1f} s")
    return total


if __name__ == "__main__":  # pragma: no cover - a command
    warm(verbose="-q" not in sys.argv[1:])
