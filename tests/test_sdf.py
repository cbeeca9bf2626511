"""The fast SDF (`sdf_grid(method="fast")`) against independent references.

References here do not share code with `spodify.encoder.sdf`'s fast path:
- distances: brute force over every face with Ericson's closest-point-on-triangle
  (float64), and pcu's closest points (`method="exact"`);
- signs: the exact generalised winding number (Van Oosterom–Strackee solid angles
  summed over every face) thresholded at ½.
Tolerances are the spec: |error| ≤ 1e-5 within 2 voxels of the surface, ≤ 1/(4R)
elsewhere; signs equal to the thresholded winding number.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from spodify.data.procedural import generate_shape
from spodify.encoder import sdf as S
from spodify.encoder.normalize import normalization_transform

# --------------------------------------------------------------------------- #
# independent references
# --------------------------------------------------------------------------- #


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Ericson, Real-Time Collision Detection §5.1.5, branch-free; p (..., 3), a/b/c broadcastable."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        out = a + ab * v[..., None] + ac * w[..., None]  # face region
        # edge regions
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    e_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    out = np.where(e_bc[..., None], b + (c - b) * t_bc[..., None], out)
    out = np.where(e_ac[..., None], a + ac * t_ac[..., None], out)
    out = np.where(e_ab[..., None], a + ab * t_ab[..., None], out)
    # vertex regions
    out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, out)
    return out


def brute_distance(v: np.ndarray, f: np.ndarray, p: np.ndarray, budget: int = 1 << 22) -> np.ndarray:
    tri = v[f]
    out = np.empty(len(p))
    step = max(1, budget // len(f))
    for s in range(0, len(p), step):
        q = p[s : s + step, None, :]
        cpt = _closest_on_triangles(q, tri[None, :, 0], tri[None, :, 1], tri[None, :, 2])
        d = np.linalg.norm(q - cpt, axis=-1)
        out[s : s + step] = np.nanmin(d, axis=1)
    return out


def exact_winding_number(v: np.ndarray, f: np.ndarray, p: np.ndarray, budget: int = 1 << 22) -> np.ndarray:
    tri = v[f]
    out = np.empty(len(p))
    step = max(1, budget // len(f))
    for s in range(0, len(p), step):
        q = p[s : s + step, None, :]
        A, B, C = tri[None, :, 0] - q, tri[None, :, 1] - q, tri[None, :, 2] - q
        la, lb, lc = (np.linalg.norm(X, axis=-1) for X in (A, B, C))
        det = (A * np.cross(B, C)).sum(-1)
        den = la * lb * lc + (A * B).sum(-1) * lc + (A * C).sum(-1) * lb + (B * C).sum(-1) * la
        out[s : s + step] = np.arctan2(det, den).sum(1) / (2 * np.pi)
    return out


# --------------------------------------------------------------------------- #
# meshes (all inside [-0.45, 0.45]³)
# --------------------------------------------------------------------------- #


def _norm(m: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    t = normalization_transform(m.vertices, 0.05)
    return t.apply(m.vertices), np.asarray(m.faces)


def sphere(subdiv: int = 2, radius: float = 0.37, center=(0.013, -0.021, 0.017)) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdiv, radius=radius)
    return np.asarray(m.vertices) + np.asarray(center), np.asarray(m.faces)


def box() -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.box((0.61, 0.43, 0.29))
    m.apply_translation((0.031, -0.017, 0.05))
    return np.asarray(m.vertices), np.asarray(m.faces)


def thin_plate() -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.box((0.7, 0.5, 0.006))  # thinner than a voxel at every tested R
    m.apply_transform(trimesh.transformations.rotation_matrix(0.3, [1, 0.5, 0]))
    return np.asarray(m.vertices), np.asarray(m.faces)


def l_shape() -> tuple[np.ndarray, np.ndarray]:
    a = trimesh.creation.box((0.6, 0.2, 0.4))
    a.apply_translation((0.0, -0.2, 0.0))
    b = trimesh.creation.box((0.2, 0.6, 0.4))
    b.apply_translation((-0.2, 0.0, 0.0))
    m = trimesh.boolean.union([a, b], engine="manifold")
    return np.asarray(m.vertices), np.asarray(m.faces)


def chair() -> tuple[np.ndarray, np.ndarray]:
    return _norm(generate_shape("chairs", 0, 0))


MESHES = {"sphere": sphere, "box": box, "thin_plate": thin_plate, "l_shape": l_shape, "chair": chair}


def reference_distance(v: np.ndarray, f: np.ndarray, R: int, fast: np.ndarray, n_check: int = 1500) -> np.ndarray:
    """pcu's closest points (the exact method's distances) on the whole grid, verified by
    brute force on random voxels and replaced by brute force wherever it disagrees
    with `fast` by more than 1e-6 (pcu's AABB query very rarely returns a farther
    triangle for a query exactly on a grid)."""
    p = S.grid_points(R)
    ref = S.unsigned_distance(v, f, p)
    rng = np.random.default_rng(0)
    sample = rng.choice(len(p), min(n_check, len(p)), replace=False)
    np.testing.assert_allclose(brute_distance(v, f, p[sample]), ref[sample], atol=1e-9)
    fa = np.abs(fast.reshape(-1).astype(np.float64))
    h = 1.0 / R
    # the fast far field is an upper bound: below pcu means pcu is the one to check
    odd = np.flatnonzero((fa < ref - 1e-7) | ((ref <= 2.5 * h) & (np.abs(fa - ref) > 1e-7)))
    if len(odd):
        ref[odd] = brute_distance(v, f, p[odd])
    return ref.reshape(R, R, R)


def check_distances(v: np.ndarray, f: np.ndarray, R: int) -> dict:
    got = S.sdf_grid(v, f, R)
    ref = reference_distance(v, f, R, got)
    h = 1.0 / R
    near = ref <= 2 * h
    err = np.abs(np.abs(got.astype(np.float64)) - ref)
    return {"near": err[near].max() if near.any() else 0.0, "far": err[~near].max() / h if (~near).any() else 0.0}


# --------------------------------------------------------------------------- #
# tests
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    "name,R",
    [("sphere", 32), ("sphere", 48), ("box", 48), ("thin_plate", 40), ("l_shape", 48), ("chair", 16), ("chair", 32)],
)
def test_fast_distances_match_brute_force(name: str, R: int) -> None:
    v, f = MESHES[name]()
    r = check_distances(v, f, R)
    assert r["near"] <= 1e-5, f"{name} R={R}: band error {r['near']:.2e} > 1e-5"
    assert r["far"] <= 0.25, f"{name} R={R}: far-field error {r['far']:.3f} voxels > 1/4"


@pytest.mark.parametrize("far_field", ["coarse8", "sweeps"])
@pytest.mark.parametrize("name,R", [("sphere", 64), ("chair", 64)])
def test_far_fields_meet_the_bound_where_the_last_level_is_not_exact(name: str, R: int, far_field: str, monkeypatch) -> None:
    """Both far fields (the default, encoder version 5, and the sweeps of versions 3–4) at a
    resolution whose last level is built from coarser ones (16³ / 32³ exact), against brute force."""
    monkeypatch.setattr(S, "_FAR_FIELD", far_field)
    v, f = MESHES[name]()
    r = check_distances(v, f, R)
    assert r["near"] <= 1e-5
    assert r["far"] <= 0.25 * (0.6 if far_field == "coarse8" else 1.0), r  # measured 0.11–0.12 for coarse8


@pytest.mark.parametrize("name,R", [("sphere", 24), ("l_shape", 24), ("chair", 24)])
def test_fast_matches_the_exact_method(name: str, R: int) -> None:
    """method="exact" (pcu closest points, pcu fast winding number) is the reference path."""
    v, f = MESHES[name]()
    fast = S.sdf_grid(v, f, R)
    exact = S.sdf_grid(v, f, R, method="exact")
    ref = reference_distance(v, f, R, fast)
    h = 1.0 / R
    near = ref <= 2 * h
    assert np.abs(np.abs(exact) - ref).max() < 1e-6 or np.mean(np.abs(np.abs(exact) - ref) > 1e-6) < 1e-3
    assert np.abs(np.abs(fast) - ref)[near].max() <= 1e-5
    assert np.abs(np.abs(fast) - np.abs(exact))[~near].max() <= h / 4
    clear = np.abs(ref) > 1e-6
    assert np.array_equal((fast < 0)[clear], (exact < 0)[clear])


def test_grid_convention_on_a_centred_sphere() -> None:
    """Cell centres x_i = (i + ½)/R − ½, index order (x, y, z): sdf = |x| − r up to faceting."""
    r = 0.3
    m = trimesh.creation.icosphere(4, radius=r)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1)[:, None]
    facet = r - np.abs((n * tri[:, 0]).sum(1)).min()  # the mesh lies within this of the sphere
    R = 24
    g = (np.arange(R) + 0.5) / R - 0.5
    np.testing.assert_allclose(S.grid_coordinates(R), g)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    analytic = np.sqrt(X**2 + Y**2 + Z**2) - r
    got = S.sdf_grid(v, f, R)
    assert got.shape == (R, R, R) and got.dtype == np.float32
    near = np.abs(analytic) <= 2.0 / R - facet
    err = np.abs(got - analytic)
    assert err[near].max() <= facet + 1e-5  # exact band: only the faceting
    assert err.max() <= facet + 0.25 / R
    # the axes are not permuted: an off-centre box has its minimum at its centre's voxel
    b = trimesh.creation.box((0.2, 0.2, 0.2))  # a cube: one deepest point, its centre
    b.apply_translation((0.2, -0.1, 0.05))
    s = S.sdf_grid(np.asarray(b.vertices), np.asarray(b.faces), R)
    i = np.unravel_index(np.argmin(s), s.shape)
    assert np.allclose([g[i[0]], g[i[1]], g[i[2]]], (0.2, -0.1, 0.05), atol=1.0 / R)
    assert s[i] < 0 and s[0, 0, 0] > 0


def _sphere_with_holes() -> tuple[np.ndarray, np.ndarray]:
    v, f = sphere(subdiv=2)
    rng = np.random.default_rng(3)
    drop = set(rng.choice(len(f), 3, replace=False).tolist())  # three single-face holes
    c = v[f].mean(1)
    drop |= set(np.flatnonzero(np.linalg.norm(c - c[0], axis=1) < 0.15).tolist())  # and a big one
    keep = np.array([i for i in range(len(f)) if i not in drop])
    return v, f[keep]


def _overlapping_spheres() -> tuple[np.ndarray, np.ndarray]:
    a = trimesh.creation.icosphere(2, radius=0.25)
    b = trimesh.creation.icosphere(2, radius=0.2)
    va = np.asarray(a.vertices) + (-0.1, 0.0, 0.02)
    vb = np.asarray(b.vertices) + (0.15, 0.05, -0.03)
    return np.concatenate([va, vb]), np.concatenate([np.asarray(a.faces), np.asarray(b.faces) + len(va)])


def _open_and_flipped() -> tuple[np.ndarray, np.ndarray]:
    """A hemisphere-like open cap, plus a closed box with inverted orientation, plus duplicated vertices."""
    s = trimesh.creation.icosphere(2, radius=0.3)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    f = f[v[f].mean(1)[:, 2] > -0.1]  # open bowl
    b = trimesh.creation.box((0.15, 0.15, 0.15))
    vb = np.asarray(b.vertices) + (0.2, 0.2, -0.3)
    fb = np.asarray(b.faces)[:, ::-1]  # inside out: winding number −1 inside
    # unmerged copy of the bowl's vertices for half of its faces (seams must not open it)
    v2 = np.concatenate([v, v])
    f2 = f.copy()
    f2[::2] += len(v)
    return np.concatenate([v2, vb]), np.concatenate([f2, fb + len(v2)])


@pytest.mark.parametrize("sign", ["winding", "abs", "repaired"])
@pytest.mark.parametrize("make", [_sphere_with_holes, _overlapping_spheres, _open_and_flipped])
def test_signs_equal_the_thresholded_winding_number(make, sign) -> None:
    """Each winding-number rule is exact: "winding" w > ½ and "abs" |w| > ½ of the faces
    as given, "repaired" w > ½ of the faces after `repair_orientation`."""
    v, f = make()
    R = 24
    p = S.grid_points(R)
    if sign == "repaired":
        V, ff = S._merge(*S._check_mesh(v, f))
        ff, _ = S.repair_orientation(V, ff)
        w = exact_winding_number(V, ff, p).reshape(R, R, R)
    else:
        w = exact_winding_number(v, f, p).reshape(R, R, R)
    ref = np.abs(w) > 0.5 if sign == "abs" else w > 0.5
    inside = S.inside_grid(v, f, R, sign=sign)
    clear = np.abs(np.abs(w) - 0.5) > 1e-6
    assert np.array_equal(inside[clear], ref[clear])
    sdf = S.sdf_grid(v, f, R, sign=sign)
    assert np.array_equal((sdf < 0)[clear], ref[clear])
    if sign == "winding":  # pcu's fast winding number agrees wherever it is not within its approximation of ½
        wf = S.winding_number(v, f, p).reshape(R, R, R)
        sure = np.abs(wf - 0.5) > 0.02
        assert np.array_equal(inside[sure], (wf > 0.5)[sure])


def test_the_rules_differ_where_they_should() -> None:
    """_open_and_flipped's box is inside out (w = −1 in it): "winding" leaves it out,
    "abs" and "repaired" put it in; the open bowl is the same under all three."""
    v, f = _open_and_flipped()
    R = 24
    g = S.grid_coordinates(R)
    i = [int(np.argmin(np.abs(g - c))) for c in (0.2, 0.2, -0.3)]  # the box's centre
    rules = {s: S.inside_grid(v, f, R, sign=s) for s in ("winding", "abs", "repaired")}
    assert not rules["winding"][tuple(i)] and rules["abs"][tuple(i)] and rules["repaired"][tuple(i)]
    above = g > -0.2  # the box spans z in [−0.375, −0.225]; the bowl is the rest
    assert np.array_equal(rules["winding"][:, :, above], rules["repaired"][:, :, above])
    assert rules["winding"][:, :, above].any()


def test_repair_orientation_undoes_flipped_patches() -> None:
    """A sphere cut into 12 patches with their own vertices, 4 reversed: after merging
    and repair every face has the original's orientation, and the sign is the clean one."""
    from spodify.data.wild import flip_parts

    v, f = sphere(subdiv=3)
    w = flip_parts(v, f, parts=12, flipped=4, seed=1)
    V, ff = S._merge(w.vertices, w.faces)
    assert len(V) == len(v)  # the patches' copies merge back
    fixed, stats = S.repair_orientation(V, ff)
    assert stats["parts"] == 1 and stats["reversed_faces"] > 0 and stats["inconsistent_edges"] == 0
    # every face's normal points away from the sphere's centre
    tri = V[fixed]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", nrm, tri.mean(1) - np.array((0.013, -0.021, 0.017))) > 0)
    R = 24
    np.testing.assert_array_equal(S.inside_grid(w.vertices, w.faces, R), S.inside_grid(v, f, R))
    assert not np.array_equal(S.inside_grid(w.vertices, w.faces, R, sign="winding"), S.inside_grid(v, f, R))


def test_repair_leaves_closed_outward_meshes_alone() -> None:
    """The procedural shapes are closed and outward: repair returns the same faces object,
    so their SDF is the one of the plain winding number (bit for bit)."""
    v, f = chair()
    V, ff = S._merge(*S._check_mesh(v, f))
    out, stats = S.repair_orientation(V, ff)
    assert out is ff and stats["reversed_faces"] == 0
    np.testing.assert_array_equal(S.sdf_grid(v, f, 24), S.sdf_grid(v, f, 24, sign="winding"))
    # a whole mesh inside out is turned outward (the sign "winding" gets wrong)
    inv = S.sdf_grid(v, f[:, ::-1], 24)
    np.testing.assert_array_equal(inv, S.sdf_grid(v, f, 24))
    assert not (S.sdf_grid(v, f[:, ::-1], 24, sign="winding") < 0).any()


def test_flood_rule_fills_the_band_and_leaks_through_holes() -> None:
    """"flood": inside = cells not reachable from the border through cells > ½ voxel from
    the surface. On a closed sphere it is the winding-number inside plus a ≤ ½-voxel
    shell; through a hole wider than that band it leaks and loses the inside."""
    v, f = sphere(subdiv=3)
    R = 32
    d = S.unsigned_distance_grid(v, f, R)
    wn = S.inside_grid(v, f, R)
    fl = S.inside_grid(v, f, R, sign="flood", distance=d)
    assert np.all(fl[wn])  # never loses inside
    assert np.all(d[fl & ~wn] <= 0.5 / R * (1 + 1e-3))  # only the band is added
    np.testing.assert_array_equal(fl, S.inside_grid(v, f, R, sign="flood"))
    hv, hf = _sphere_with_holes()
    assert S.inside_grid(hv, hf, R, sign="flood")[wn].mean() < 0.5  # leaked: most of the inside lost
    with pytest.raises(ValueError, match="sign rule"):
        S.inside_grid(v, f, R, sign="parity")


def test_holes_need_the_cap_correction() -> None:
    """The crossing count alone (caps ignored) is wrong near the big hole: the test above can fail."""
    v, f = _sphere_with_holes()
    R = 24
    V, T, ncap = S._closed_chain(*S._check_mesh(v, f))
    assert ncap > 0
    n = S._crossing_count(V, T, R)
    w = exact_winding_number(v, f, S.grid_points(R)).reshape(R, R, R)
    clear = np.abs(w - 0.5) > 1e-6
    assert not np.array_equal((n >= 1)[clear], (w > 0.5)[clear])


def test_watertight_sign_needs_no_winding_number(monkeypatch) -> None:
    """A closed mesh takes the crossing count alone: the cap path is never entered."""
    called = []
    monkeypatch.setattr(S, "_inside_with_caps", lambda *a, **k: called.append(1))
    monkeypatch.setattr(S, "_inside_with_cap_tree", lambda *a, **k: called.append(1))
    v, f = chair()
    inside = S.inside_grid(v, f, 24)
    assert not called and inside.any()


def test_degenerate_and_duplicate_triangles() -> None:
    v, f = box()
    # a zero-area triangle on an edge, a needle, and a duplicated face
    extra_v = np.array([v[0], v[1], (v[0] + v[1]) / 2, v[2] + 1e-13])
    n = len(v)
    v2 = np.concatenate([v, extra_v])
    f2 = np.concatenate([f, [[n, n + 1, n + 2], [2, 2, n + 3], f[0]]])
    R = 24
    got = S.sdf_grid(v2, f2, R)
    assert np.isfinite(got).all()
    # brute force only: pcu mis-measures points whose nearest triangle it takes to be a
    # degenerate one (NaN barycentrics); the extra triangles lie on the box, so the
    # box's own faces give the true distance
    ref = brute_distance(v, f, S.grid_points(R)).reshape(R, R, R)
    h = 1.0 / R
    near = ref <= 2 * h
    assert np.abs(np.abs(got) - ref)[near].max() <= 1e-5
    assert np.abs(np.abs(got) - ref)[~near].max() <= h / 4
    base = S.sdf_grid(v, f, R)
    np.testing.assert_array_equal(got < 0, base < 0)


def test_band_width_and_api() -> None:
    v, f = chair()
    R = 16
    a = S.sdf_grid(v, f, R, band=2.0)
    b = S.sdf_grid(v, f, R, band=4.0)  # a wider exact band changes nothing beyond the tolerance
    assert np.abs(a - b).max() <= 0.25 / R
    with pytest.raises(ValueError):
        S.sdf_grid(v, f, R, method="nope")
    with pytest.raises(ValueError):
        S.sdf_grid(v, np.zeros((0, 3), int), R)
    # the point-wise helpers keep working
    p = S.grid_points(R)[:50]
    np.testing.assert_allclose(S.unsigned_distance(v, f, p), brute_distance(v, f, p), atol=1e-9)
    assert S.signed_distance(v, f, p).shape == (50,)


def test_threads_give_the_same_field() -> None:
    v, f = sphere()
    a = S.sdf_grid(v, f, 32, workers=1)
    b = S.sdf_grid(v, f, 32, workers=3)
    np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------- #
# meshes from the wild, made from CGAL's real meshes (spodify.data.wild)
# --------------------------------------------------------------------------- #
def _wild_case(cgal_meshes, case: str, name: str = "cow"):
    from spodify.data.wild import make_wild

    m = trimesh.load(cgal_meshes / f"{name}.off", process=False, force="mesh")
    w = make_wild(case, np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64), seed=0)
    t = normalization_transform(w.vertices, 0.05)
    return w, t


def _hole_bound(w, t, R: int) -> np.ndarray:
    """Σ over punched discs of a bound on |winding number| of the removed faces, (R, R, R):
    where it is below ½ the damaged mesh's w = w_clean − w_removed keeps w_clean's side."""
    v, f = t.apply(w.solids[0][0]), w.solids[0][1]
    c = w.solids[0][0][f].mean(1)
    p = S.grid_points(R)
    bound = np.zeros(len(p))
    for q in w.holes:
        gone = f[np.linalg.norm(c - q[:3], axis=1) < q[3]]
        tri = v[gone]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
        cen = tri.reshape(-1, 3).mean(0)
        rad = np.linalg.norm(tri.reshape(-1, 3) - cen, axis=1).max()
        d = np.linalg.norm(p - cen, axis=1) - rad
        with np.errstate(divide="ignore"):
            bound += np.where(d > 0, np.minimum(0.5 * len(gone), area / (4 * np.pi * np.maximum(d, 1e-300) ** 2)), 0.5 * len(gone))
    return bound.reshape(R, R, R)


@pytest.mark.cgal
@pytest.mark.parametrize("case", ["soup", "flipped", "overlap", "holes"])
def test_wild_meshes_keep_the_clean_inside(cgal_meshes, case) -> None:
    """CGAL's cow as a soup, with 4 of 12 patches reversed, with two overlapping copies
    (one inside out), with 8 punched holes: the default sign equals the clean original's
    inside (the union of the solids) at every cell; with holes, wherever the removed
    faces' winding number cannot reach ½ — and the plain winding number > ½ does not
    (flipped and overlap: it loses the reversed parts)."""
    R = 40
    w, t = _wild_case(cgal_meshes, case)
    v = t.apply(w.vertices)
    truth = np.zeros((R,) * 3, bool)
    for sv, sf in w.solids:
        truth |= S.inside_grid(t.apply(sv), sf, R)
    got = S.sdf_grid(v, w.faces, R) < 0
    if case == "holes":
        free = _hole_bound(w, t, R) < 0.5
        assert free.mean() > 0.9
        np.testing.assert_array_equal(got[free], truth[free])
        assert np.mean(got != truth) < 0.001  # the share: within the discs' reach only
    else:
        np.testing.assert_array_equal(got, truth)
    plain = S.inside_grid(v, w.faces, R, sign="winding")
    if case == "flipped":
        assert np.mean(plain != truth) > 0.001
    if case == "overlap":  # the inward copy: w = −1 outside the body, 0 inside it
        inward = S.inside_grid(t.apply(w.solids[2][0]), w.solids[2][1], R)
        assert np.mean(plain[inward]) < 0.5 and np.all(got[inward])
    # pcu's fast winding number (the "exact" method's sign) is the plain rule, not ours
    if case == "flipped":
        wf = S.winding_number(v, w.faces, S.grid_points(R)).reshape(R, R, R)
        assert np.mean((wf > 0.5) != truth) > 0.001
        exact = S.sdf_grid(v, w.faces, R, method="exact") < 0  # pcu on the repaired faces
        assert np.mean(exact != truth) < 1e-4


@pytest.mark.cgal
def test_wild_meshes_reconstruct_like_the_clean_one(cgal_meshes) -> None:
    """The encoder's low-pass reconstruction (R = 32) of each damaged cow is within 1.5×
    the Chamfer of its clean original's own reconstruction (the cow; for the
    overlapping parts, their union, built by manifold3d), both against the clean surface.
    Measured at R = 64: soup and flipped 1.00×, overlap 1.06×, holes 1.30× (the caps'
    surface across each hole differs from the removed faces)."""
    from spodify.config import EncoderConfig
    from spodify.encoder.decode import decode_coefficients
    from spodify.encoder.encode import encode_mesh, encoder_settings
    from spodify.encoder.wavelet import lowpass_shape
    from spodify.pipeline.reconstruct import compare_meshes

    R = 32
    settings = encoder_settings(EncoderConfig(resolution=R))

    def chamfer(mesh: trimesh.Trimesh, clean: trimesh.Trimesh) -> float:
        row, _ = encode_mesh(mesh, settings)
        recon = decode_coefficients(row[None], settings, lowpass_shape(R))[0]
        return compare_meshes(clean, recon, 1.0 / 0.9, n_points=20000)["chamfer"]

    for case in ("soup", "flipped", "overlap", "holes"):
        w, t = _wild_case(cgal_meshes, case)
        solids = [trimesh.Trimesh(t.apply(sv), sf, process=False) for sv, sf in w.solids]
        clean = solids[0] if len(solids) == 1 else trimesh.boolean.union(solids, engine="manifold")
        ref = chamfer(trimesh.Trimesh(w.solids[0][0], w.solids[0][1], process=False) if len(solids) == 1 else clean, clean)
        got = chamfer(trimesh.Trimesh(w.vertices, w.faces, process=False), clean)
        assert got < 1.5 * ref, (case, got, ref)


# --------------------------------------------------------------------------- #
# the caps' winding number: groups and tree give the exact decision (issue 24)
# --------------------------------------------------------------------------- #
def _open_shell(v: np.ndarray, f: np.ndarray, holes: int, seed: int = 0) -> np.ndarray:
    """Faces of a shell with `holes` random single faces removed (hundreds of boundary loops)."""
    keep = np.ones(len(f), bool)
    keep[np.random.default_rng(seed).choice(len(f), holes, replace=False)] = False
    return f[keep]


def _cut_sphere() -> tuple[np.ndarray, np.ndarray]:
    """A sphere cut by a plane: one long boundary loop, the cap tree's case."""
    v, f = sphere(subdiv=3)
    return v, f[v[f].mean(1)[:, 2] < 0.15]


@pytest.mark.parametrize("method", ["groups", "tree", "fwn"])
@pytest.mark.parametrize("sign", ["winding", "abs"])
@pytest.mark.parametrize("make", [_sphere_with_holes, _cut_sphere, lambda: (sphere()[0], _open_shell(*sphere(), 60))])
def test_cap_methods_equal_the_thresholded_winding_number(make, sign, method, monkeypatch) -> None:
    """The cap evaluators (the groups of fan triangles, the tree over balanced caps, pcu's fast
    winding number with the exact sum near ½) decide every cell as the brute-force winding
    number does."""
    monkeypatch.setattr(S, "_CAPS_METHOD", method)
    v, f = make()
    R = 24
    got = S.inside_grid(v, f, R, sign=sign)
    w = exact_winding_number(v, f, S.grid_points(R)).reshape(R, R, R)
    want = (np.abs(w) > 0.5) if sign == "abs" else (w > 0.5)
    clear = np.abs(np.abs(w) - 0.5) > 1e-9
    np.testing.assert_array_equal(got[clear], want[clear])


def test_balanced_caps_close_the_chain() -> None:
    """The balanced-diagonal caps leave no boundary: every directed edge of S + C cancels."""
    v, f = _cut_sphere()
    V, ff = S._merge(*S._check_mesh(v, f))
    V2, T, ncap, loop = S._close_balanced(V, ff)
    assert ncap > 0 and len(V2) == len(V) and len(loop) == ncap
    E = np.stack([T, np.roll(T, -1, axis=1)], -1).reshape(-1, 2)
    key = np.minimum(E[:, 0], E[:, 1]) * len(V) + np.maximum(E[:, 0], E[:, 1])
    net = np.zeros(key.max() + 1, np.int64)
    np.add.at(net, key, np.where(E[:, 0] < E[:, 1], 1, -1))
    assert not net.any()


@pytest.mark.cgal
@pytest.mark.parametrize("name", ["elephant-with-holes.off", "pig.stl", "b9_mesh.off", "fandisk.off"])
def test_cap_methods_agree_on_cgal_meshes(cgal_meshes, name, monkeypatch) -> None:
    """CGAL's meshes with holes (154 loops in the elephant, 426 in pig.stl, 76 long ones in
    b9_mesh) and an open shell of the fandisk (300 faces removed: ~300 loops): the tree, the
    groups, the fast winding number and `auto` give the same inside at every cell."""
    path = cgal_meshes / name
    if not path.exists():
        pytest.skip(f"{name} is not in this CGAL data set")
    m = trimesh.load(path, process=False, force="mesh")
    v, f = _norm(m)
    if name == "fandisk.off":
        f = _open_shell(v, f, 300)
    R = 32
    got = {}
    for method in ("groups", "tree", "fwn", "auto"):
        monkeypatch.setattr(S, "_CAPS_METHOD", method)
        got[method] = S.inside_grid(v, f, R)
    np.testing.assert_array_equal(got["tree"], got["groups"])
    np.testing.assert_array_equal(got["fwn"], got["groups"])
    np.testing.assert_array_equal(got["auto"], got["groups"])
    assert got["groups"].any()


def test_fwn_caps_sum_exactly_near_one_half(monkeypatch) -> None:
    """"fwn": the flagged cells within the margin of ½ are summed over every cap (a margin
    of 1 sends every flagged cell there, 0 none), and either way each cell is the brute-force
    decision away from ½ — so the fast winding number's sign convention and the exact
    kernel's are both checked; "auto" takes the groups where few cells are flagged."""
    v, f = _cut_sphere()
    R = 24
    w = exact_winding_number(v, f, S.grid_points(R)).reshape(R, R, R)
    monkeypatch.setattr(S, "_CAPS_METHOD", "fwn")
    exact = {}
    for margin in (0.0, 1.0):
        monkeypatch.setattr(S, "_FWN_MARGIN", margin)
        got = S.inside_grid(v, f, R, sign="winding")
        exact[margin] = S._CAP_STATS["exact_cells"]
        clear = np.abs(w - 0.5) > 0.02
        np.testing.assert_array_equal(got[clear], (w > 0.5)[clear])
    assert exact[0.0] == 0 and exact[1.0] == S._CAP_STATS["cells"] > 0
    monkeypatch.setattr(S, "_CAPS_METHOD", "auto")
    monkeypatch.setattr(S, "_FWN_MIN_CELLS_PER_FACE", 10**6)
    got = S.inside_grid(v, f, R, sign="winding")  # the groups on the cells already flagged
    assert S._CAP_STATS["method"] == "groups"
    monkeypatch.setattr(S, "_CAPS_METHOD", "groups")  # the groups computing their own bound
    np.testing.assert_array_equal(got, S.inside_grid(v, f, R, sign="winding"))


@pytest.mark.slow
def test_warm_compiles_every_kernel() -> None:
    """`python -m spodify.encoder.warm` runs every path (and a second run only loads)."""
    from spodify.encoder.warm import warm

    assert warm(verbose=False) > 0


_ENCODE_ROWS = """
import sys
import numpy as np
from spodify.config import EncoderConfig
from spodify.data.procedural import generate_shape
from spodify.encoder.encode import encode_mesh, encoder_settings
s = encoder_settings(EncoderConfig(resolution=64, workers=1))
np.save(sys.argv[1], np.stack([encode_mesh(generate_shape("chairs", i), s)[0] for i in range(4)]))
"""


@pytest.mark.slow
def test_compiled_and_cached_kernels_give_the_same_bits(tmp_path) -> None:
    """A kernel compiled in this process and the same kernel loaded from numba's cache give the
    same coefficients, bit for bit: a store's rows must not depend on whether a worker compiled.
    (With fastmath flags on one kernel, `reassoc`/`contract`, these 4 chairs differed in
    1202 of 4 × 34³ coefficients, by up to 1.3e-3: the far field at 64³.)"""
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), OMP_NUM_THREADS="1")
    rows = []
    for run in ("compiles", "loads"):
        out = tmp_path / f"{run}.npy"
        subprocess.run([sys.executable, "-c", _ENCODE_ROWS, str(out)], env=env, check=True, timeout=600)
        rows.append(np.load(out))
    assert any((tmp_path / "numba").rglob("*.nbi")), "the first run wrote no cache"
    np.testing.assert_array_equal(rows[0], rows[1])
    # and the install's cache (this process) gives the same
    from spodify.config import EncoderConfig
    from spodify.encoder.encode import encode_mesh, encoder_settings

    s = encoder_settings(EncoderConfig(resolution=64, workers=1))
    np.testing.assert_array_equal(rows[1], np.stack([encode_mesh(generate_shape("chairs", i), s)[0] for i in range(4)]))
