"""Meshes "from the wild", made from a clean closed mesh: the defects of CAD exports.

Each function takes a clean, closed, outward-oriented mesh (vertices (V, 3) float64,
faces (F, 3) int64) and returns a damaged copy whose true inside is known from the
original (`expected_inside`):

  triangle_soup   every face carries its own three vertices, faces shuffled
  flip_parts      the surface cut into patches, each its own set of vertices
                  (a component of the soup), a few patches reversed
  overlap_parts   two shrunken copies pushed half into the body (a pin in a body),
                  the second one oriented inward
  punch_holes     faces removed in small discs around random surface points

`WILD_CASES` maps the case names of the benchmark and the tests to these functions.
"""

from __future__ import annotations

import numpy as np

__all__ = ["triangle_soup", "flip_parts", "overlap_parts", "punch_holes", "WildMesh", "make_wild", "WILD_CASES"]


class WildMesh:
    """A damaged mesh and what its inside should be.

    `vertices`, `faces`: the damaged mesh. `solids`: the closed outward meshes whose
    union is the true inside. `holes`: (K, 4) centre and radius of every punched
    disc (empty otherwise), near which the inside is not defined by the damaged mesh."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, solids: list[tuple[np.ndarray, np.ndarray]], holes: np.ndarray | None = None) -> None:
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        self.solids = solids
        self.holes = np.zeros((0, 4)) if holes is None else holes


def triangle_soup(v: np.ndarray, f: np.ndarray, seed: int = 0) -> WildMesh:
    """Every face its own vertices (3F of them, exact copies), faces in random order."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(f))
    sv = v[f[order]].reshape(-1, 3)
    return WildMesh(sv, np.arange(len(sv)).reshape(-1, 3), [(v, f)])


def _patches(v: np.ndarray, f: np.ndarray, parts: int, rng: np.random.Generator) -> np.ndarray:
    """(F,) patch label of every face: nearest of `parts` random face centroids."""
    c = v[f].mean(1)
    seeds = c[rng.choice(len(f), parts, replace=False)]
    return np.argmin(((c[:, None, :] - seeds[None]) ** 2).sum(-1), axis=1)


def flip_parts(v: np.ndarray, f: np.ndarray, parts: int = 12, flipped: int = 4, seed: int = 0) -> WildMesh:
    """The surface cut into `parts` patches with separate vertex copies; `flipped` of them reversed."""
    rng = np.random.default_rng(seed)
    label = _patches(v, f, parts, rng)
    flip = rng.choice(parts, flipped, replace=False)
    verts, faces, n = [], [], 0
    for p in range(parts):
        fp = f[label == p]
        if len(fp) == 0:
            continue
        used, local = np.unique(fp, return_inverse=True)
        local = local.reshape(-1, 3)
        if p in flip:
            local = local[:, ::-1]
        verts.append(v[used])
        faces.append(local + n)
        n += len(used)
    return WildMesh(np.concatenate(verts), np.concatenate(faces), [(v, f)])


def overlap_parts(v: np.ndarray, f: np.ndarray, seed: int = 0) -> WildMesh:
    """The mesh plus two copies at 0.35 scale centred on two surface points (half of each
    copy inside the body); the second copy is oriented inward, as CAD parts often are."""
    rng = np.random.default_rng(seed)
    lo, hi = v.min(0), v.max(0)
    centre = 0.5 * (lo + hi)
    solids = [(v, f)]
    verts, faces, n = [v], [f], len(v)
    for k, pick in enumerate(rng.choice(len(v), 2, replace=False)):
        part = (v - centre) * 0.35 + v[pick]
        solids.append((part, f))
        verts.append(part)
        faces.append((f[:, ::-1] if k == 1 else f) + n)
        n += len(part)
    return WildMesh(np.concatenate(verts), np.concatenate(faces), solids)


def punch_holes(v: np.ndarray, f: np.ndarray, holes: int = 8, radius: float = 0.03, seed: int = 0) -> WildMesh:
    """Faces whose centroid lies within `radius` × (bounding-box diagonal) of `holes`
    random face centroids removed. `holes` of the result: (K, 4) centre, radius."""
    rng = np.random.default_rng(seed)
    c = v[f].mean(1)
    r = radius * float(np.linalg.norm(v.max(0) - v.min(0)))
    centres = c[rng.choice(len(f), holes, replace=False)]
    drop = np.zeros(len(f), bool)
    for q in centres:
        drop |= np.linalg.norm(c - q, axis=1) < r
    return WildMesh(v, f[~drop], [(v, f)], np.concatenate([centres, np.full((holes, 1), r)], 1))


def make_wild(case: str, v: np.ndarray, f: np.ndarray, seed: int = 0) -> WildMesh:
    """One of WILD_CASES applied to a clean mesh; "clean" returns it unchanged."""
    if case == "clean":
        return WildMesh(v, f, [(v, f)])
    if case not in WILD_CASES:
        raise ValueError(f"unknown wild-mesh case {case!r}; expected one of {['clean', *WILD_CASES]}")
    return WILD_CASES[case](v, f, seed=seed)


WILD_CASES = {"soup": triangle_soup, "flipped": flip_parts, "overlap": overlap_parts, "holes": punch_holes}
