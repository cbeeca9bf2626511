"""Tests of spodify.metrics on hand-built cases with known answers.

Reference implementations here are written from PointFlow's definitions
(``metrics/evaluation_metrics.py``) in the most literal, slow form, to pin down the
conventions (orientation of the matrices, self-exclusion, grid, log base).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.distance import cdist

from spodify.data.meshio import collapsed_faces
from spodify.metrics import (
    chamfer_distance,
    generation_metrics,
    jsd_between_point_cloud_sets,
    mesh_components,
    mesh_quality,
    meshes_to_pointclouds,
    mmd_cov,
    normalize_unit_cube,
    normalize_unit_sphere,
    novelty,
    occupancy_grid,
    one_nn_accuracy,
    pairwise_chamfer,
    pairwise_emd,
    sample_surface,
)

torch.set_num_threads(1)


# ----------------------------------------------------------------------------- helpers
def cd_ref(a: np.ndarray, b: np.ndarray) -> float:
    """Brute-force float64 Chamfer: squared NN distances, both directions, summed."""
    d = cdist(np.asarray(a, np.float64), np.asarray(b, np.float64), "sqeuclidean")
    return float(d.min(axis=1).mean() + d.min(axis=0).mean())


def cd_matrix_ref(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    return np.array([[cd_ref(a, b) for b in Y] for a in X])


def rand_clouds(rng: np.random.Generator, n: int, p: int, spread: float = 1.0) -> np.ndarray:
    return ((rng.random((n, p, 3)) - 0.5) * spread).astype(np.float32)


def slot_clouds(rng: np.random.Generator, slots: list[tuple[str, str]], p: int = 64):
    """Pairs of nearby clouds ("slots") far from each other; returns samples, refs.

    Each slot holds two clouds: a shared base cloud plus small independent jitter,
    translated to its own location (x = 10 k + k², gaps 11, 13, 15, ...), so a cloud's
    nearest other cloud is always the other member of its slot.
    """
    samples, refs = [], []
    for k, kinds in enumerate(slots):
        base = rng.random((p, 3)) * 0.5 + np.array([10.0 * k + k * k, 0.0, 0.0])
        for kind in kinds:
            c = base + rng.normal(scale=1e-3, size=base.shape)
            (samples if kind == "s" else refs).append(c)
    return np.asarray(samples, np.float32), np.asarray(refs, np.float32)


# ----------------------------------------------------------------------------- Chamfer
def test_chamfer_matches_float64_bruteforce():
    rng = np.random.default_rng(0)
    X = rand_clouds(rng, 5, 300)
    Y = rand_clouds(rng, 4, 257)  # P != Q, Q not a multiple of anything
    ref = cd_matrix_ref(X, Y)
    got = pairwise_chamfer(X, Y, progress=False)
    assert got.shape == (5, 4) and got.dtype == np.float64
    np.testing.assert_allclose(got, ref, rtol=1e-4)
    np.testing.assert_allclose(pairwise_chamfer(X, Y, progress=False, dtype=torch.float64), ref, rtol=1e-10)
    assert chamfer_distance(X[0], Y[0]) == pytest.approx(ref[0, 0], rel=1e-10)


def test_chamfer_on_surface_samples_2048_points():
    # realistic scale: two different shapes in the unit cube, small NN distances
    box = trimesh.creation.box(extents=(1.0, 0.6, 0.4))
    sph = trimesh.creation.icosphere(subdivisions=3, radius=0.45)
    X = np.stack([sample_surface(box, 2048, seed=1), sample_surface(sph, 2048, seed=2)])
    Y = np.stack([sample_surface(box, 2048, seed=3), sample_surface(sph, 2048, seed=4)])
    np.testing.assert_allclose(pairwise_chamfer(X, Y, progress=False), cd_matrix_ref(X, Y), rtol=1e-4)


def test_chamfer_blocking_does_not_change_results():
    rng = np.random.default_rng(1)
    X, Y = rand_clouds(rng, 7, 130), rand_clouds(rng, 3, 90)
    base = pairwise_chamfer(X, Y, progress=False, dtype=torch.float64, engine="torch")
    for bs, mb in [(1, 1), (2, 8 * 90 * 7), (5, 10**9), (64, 4096)]:  # incl. 1-point chunks, partial chunks
        np.testing.assert_allclose(
            pairwise_chamfer(X, Y, batch_size=bs, max_block_bytes=mb, progress=False, dtype=torch.float64, engine="torch"),
            base, rtol=1e-12)


def test_chamfer_symmetric_and_zero_for_identical():
    rng = np.random.default_rng(2)
    X, Y = rand_clouds(rng, 4, 200), rand_clouds(rng, 3, 200)
    np.testing.assert_allclose(pairwise_chamfer(X, Y, progress=False),
                               pairwise_chamfer(Y, X, progress=False).T, rtol=1e-5)
    # Y = None: upper triangle mirrored, exact zero diagonal, equals the full computation
    S = pairwise_chamfer(X, progress=False)
    assert np.array_equal(S, S.T) and np.all(np.diag(S) == 0)
    full = pairwise_chamfer(X, X.copy(), progress=False)
    off = ~np.eye(4, dtype=bool)
    np.testing.assert_allclose(S[off], full[off], rtol=1e-5)
    assert np.all(np.abs(np.diag(full)) < 1e-6)  # identical clouds: 0 up to float32 rounding
    assert chamfer_distance(X[0], X[0]) == 0.0
    # a permuted copy of the same points is the same cloud
    assert chamfer_distance(X[1], X[1][rng.permutation(200)]) == 0.0


def test_chamfer_is_squared_not_plain():
    a = np.zeros((1, 3))
    b = np.array([[3.0, 4.0, 0.0]])  # distance 5
    assert chamfer_distance(a, b) == pytest.approx(50.0)  # 25 + 25


def test_chamfer_rejects_bad_input():
    with pytest.raises(ValueError):
        pairwise_chamfer(np.zeros((2, 5, 2)), progress=False)
    bad = np.zeros((2, 5, 3))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError):
        pairwise_chamfer(bad, progress=False)


# ----------------------------------------------------------------------------- MMD / COV / 1-NNA
def pointflow_style_mmd_cov(d_sr: np.ndarray) -> tuple[float, float]:
    """lgan_mmd_cov on the (N_sample, N_ref) matrix, in torch."""
    t = torch.as_tensor(d_sr)
    mmd = t.min(dim=0).values.mean().item()
    cov = t.min(dim=1).indices.unique().numel() / t.shape[1]
    return mmd, cov


def pointflow_style_1nna(d_rr, d_rs, d_ss) -> float:
    """knn(Mxx=M_rr, Mxy=M_rs, Myy=M_ss, k=1)['acc'] with M_rs of shape (N_ref, N_sample)."""
    rr, rs, ss = (torch.as_tensor(a) for a in (d_rr, d_rs, d_ss))
    n0, n1 = rr.shape[0], ss.shape[0]
    label = torch.cat([torch.ones(n0), torch.zeros(n1)]).double()
    big = torch.cat([torch.cat([rr, rs], 1), torch.cat([rs.t(), ss], 1)], 0)
    big = big + torch.diag(torch.full((n0 + n1,), float("inf"), dtype=big.dtype))
    _, idx = big.topk(1, dim=0, largest=False)
    pred = (label.index_select(0, idx[0]) >= 0.5).double()
    return (pred == label).double().mean().item() * 100.0


def test_mmd_cov_nna_match_pointflow_conventions_on_random_matrices():
    rng = np.random.default_rng(3)
    n, m = 9, 6
    pts = rng.random((n + m, 4))  # any metric space; no ties
    full = cdist(pts, pts)
    d_rr, d_ss, d_sr = full[:m, :m], full[m:, m:], full[m:, :m]
    mmd, cov, nearest = mmd_cov(d_sr)
    pf_mmd, pf_cov = pointflow_style_mmd_cov(d_sr)
    assert mmd == pytest.approx(pf_mmd) and cov == pytest.approx(pf_cov)
    assert np.array_equal(nearest, d_sr.argmin(axis=1))
    acc = one_nn_accuracy(d_ss, d_sr, d_rr)["acc"]
    assert acc == pytest.approx(pointflow_style_1nna(d_rr, d_sr.T, d_ss))


def test_identical_sets_mmd_zero_cov_full():
    rng = np.random.default_rng(4)
    R = rand_clouds(rng, 8, 256)
    res = generation_metrics(R.copy(), R, progress=False)
    assert res["mmd_cd_raw"] < 1e-8 and res["mmd_cd"] < 1e-5
    assert res["cov_cd"] == 100.0
    assert res["jsd"] == 0.0
    assert (res["N"], res["M"], res["P"]) == (8, 8, 256)
    # exact duplicates are memorisation: every cloud's nearest other cloud is its twin
    # with the opposite label, so leave-one-out 1-NN is always wrong (PointFlow gives
    # 0 % here, not 50 %; 50 % is the value for two i.i.d. draws, see below).
    assert res["nna_cd"] == 0.0


def test_nna_fifty_percent_hand_built():
    # interleaved slots: (s, r) and (r, s) slots are misclassified, (r, r) and (s, s)
    # slots classified correctly -> 4 of 8 correct
    rng = np.random.default_rng(5)
    S, R = slot_clouds(rng, [("s", "r"), ("r", "r"), ("s", "s"), ("r", "s")])
    res = generation_metrics(S, R, progress=False)
    assert res["nna_cd"] == 50.0
    assert res["nna_cd_acc_ref"] == 50.0 and res["nna_cd_acc_sample"] == 50.0
    # COV: the samples of slots 0 and 3 pick their slot's reference, both samples of
    # slot 2 pick slot 1 (gap 13 < 15), with this seed the same reference: 3 of 4 covered
    assert res["cov_cd"] == 75.0


def _nna_by_hand(points_s: np.ndarray, points_r: np.ndarray) -> tuple[float, float]:
    """(% of references whose nearest other point is a reference, % of samples whose nearest other is a sample),
    by a plain loop over 1-D points (|a − b| distances)."""
    allp = [(x, "r") for x in points_r] + [(x, "s") for x in points_s]
    hits = {"r": [], "s": []}
    for i, (x, lab) in enumerate(allp):
        j = min((k for k in range(len(allp)) if k != i), key=lambda k: abs(allp[k][0] - x))
        hits[lab].append(allp[j][1] == lab)
    return 100.0 * np.mean(hits["r"]), 100.0 * np.mean(hits["s"])


def test_nna_per_set_accuracies_are_each_over_their_own_set():
    """An asymmetric case: references 0 and 10, samples 0.5, 0.6, 9.5. Both references' nearest
    neighbours are samples (0 % of references right); samples 0.5 and 0.6 find each other, 9.5 finds
    reference 10 (2 of 3 samples right); overall 2 of 5."""
    S, R = np.array([0.5, 0.6, 9.5]), np.array([0.0, 10.0])
    dist = lambda a, b: np.abs(a[:, None] - b[None, :])  # noqa: E731
    res = one_nn_accuracy(dist(S, S), dist(S, R), dist(R, R))
    assert res["acc_ref"] == 0.0
    assert res["acc_sample"] == pytest.approx(200 / 3)
    assert res["acc"] == pytest.approx(40.0)
    assert (res["acc_ref"], res["acc_sample"]) == pytest.approx(_nna_by_hand(S, R))
    rng = np.random.default_rng(3)  # and on random sets of unequal size, against the loop
    for n, m in ((5, 9), (11, 4)):
        S, R = rng.random(n), rng.random(m) * 1.5
        res = one_nn_accuracy(dist(S, S), dist(S, R), dist(R, R))
        assert (res["acc_ref"], res["acc_sample"]) == pytest.approx(_nna_by_hand(S, R))
        assert res["acc"] == pytest.approx((m * res["acc_ref"] + n * res["acc_sample"]) / (n + m))


def test_nna_iid_sets_near_fifty_percent():
    rng = np.random.default_rng(6)
    base = rng.random((48, 3))
    clouds = base[None] + rng.normal(scale=0.3, size=(160, 1, 3)) + rng.normal(scale=0.01, size=(160, 48, 3))
    res = generation_metrics(clouds[:80], clouds[80:], progress=False)
    assert 35.0 <= res["nna_cd"] <= 65.0


def test_nna_disjoint_far_sets_hundred_percent():
    rng = np.random.default_rng(7)
    S = rand_clouds(rng, 6, 128)
    R = rand_clouds(rng, 5, 128) + np.float32(50.0)
    res = generation_metrics(S, R, progress=False)
    assert res["nna_cd"] == 100.0
    assert res["nna_cd_acc_ref"] == 100.0 and res["nna_cd_acc_sample"] == 100.0


def test_cov_collapse_onto_one_reference():
    rng = np.random.default_rng(8)
    M = 7
    R = rand_clouds(rng, M, 200)
    S = np.repeat(R[2:3], 5, axis=0)  # every sample is reference 2
    res = generation_metrics(S, R, progress=False)
    assert res["cov_cd"] == pytest.approx(100.0 / M)
    expected_mmd = np.mean([0.0 if j == 2 else cd_ref(R[2], R[j]) for j in range(M)])
    assert res["mmd_cd_raw"] == pytest.approx(expected_mmd, rel=1e-4, abs=1e-8)
    assert res["mmd_cd"] == pytest.approx(1e3 * res["mmd_cd_raw"])


def test_every_metric_is_permutation_invariant():
    rng = np.random.default_rng(9)
    S = rand_clouds(rng, 7, 96, spread=0.9)
    R = rand_clouds(rng, 6, 96, spread=0.9)
    R[:2] = S[:2] + rng.normal(scale=0.01, size=S[:2].shape).astype(np.float32)
    a = generation_metrics(S, R, progress=False, dtype=torch.float64)
    ps, pr = rng.permutation(7), rng.permutation(6)
    S2 = np.stack([c[rng.permutation(96)] for c in S[ps]])  # shapes and points shuffled
    R2 = np.stack([c[rng.permutation(96)] for c in R[pr]])
    b = generation_metrics(S2, R2, progress=False, dtype=torch.float64)
    for k in ("mmd_cd", "mmd_cd_raw", "cov_cd", "nna_cd", "nna_cd_acc_ref", "nna_cd_acc_sample", "jsd"):
        assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-12), k


# ----------------------------------------------------------------------------- JSD
def pointflow_style_jsd(sample_pcs: np.ndarray, ref_pcs: np.ndarray, resolution: int = 28) -> float:
    """Literal loop version of jsd_between_point_cloud_sets (sklearn NN, scipy entropy)."""
    from scipy.stats import entropy
    from sklearn.neighbors import NearestNeighbors

    grid = np.ndarray((resolution, resolution, resolution, 3), np.float32)
    spacing = 1.0 / float(resolution - 1)
    for i in range(resolution):
        for j in range(resolution):
            for k in range(resolution):
                grid[i, j, k] = (i * spacing - 0.5, j * spacing - 0.5, k * spacing - 0.5)
    grid = grid.reshape(-1, 3)
    grid = grid[np.linalg.norm(grid, axis=1) <= 0.5]
    nn = NearestNeighbors(n_neighbors=1).fit(grid)

    def counts(pcs):
        c = np.zeros(len(grid))
        for pc in pcs:
            _, ind = nn.kneighbors(pc)
            for i in np.squeeze(ind):
                c[i] += 1
        return c

    p, q = counts(sample_pcs), counts(ref_pcs)
    p, q = p / p.sum(), q / q.sum()
    return entropy((p + q) / 2, base=2) - (entropy(p, base=2) + entropy(q, base=2)) / 2


def test_jsd_matches_pointflow_definition():
    rng = np.random.default_rng(10)
    S = rng.normal(scale=0.2, size=(6, 300, 3)).astype(np.float32)
    R = (rng.random((5, 300, 3)) - 0.5).astype(np.float32)  # cube corners snap into the sphere
    got = jsd_between_point_cloud_sets(S, R)
    assert got == pytest.approx(pointflow_style_jsd(S, R), abs=1e-12)
    assert 0.0 < got < 1.0


def test_jsd_self_zero_and_disjoint_one_bit():
    rng = np.random.default_rng(11)
    A = rng.uniform(-0.45, -0.1, size=(4, 500, 3)).astype(np.float32)
    B = rng.uniform(0.1, 0.45, size=(3, 500, 3)).astype(np.float32)
    assert jsd_between_point_cloud_sets(A, A) == 0.0
    assert jsd_between_point_cloud_sets(A, B) == pytest.approx(1.0, abs=1e-12)
    assert len(occupancy_grid(28)) == 10144


# ----------------------------------------------------------------------------- EMD
def test_emd_exact_known_values():
    rng = np.random.default_rng(12)
    a = rng.random((40, 3))
    t = np.array([0.3, -0.4, 0.0])  # |t| = 0.5; W1 of a translation is |t|
    X = np.stack([a, a[rng.permutation(40)]])
    Y = np.stack([a + t])
    d = pairwise_emd(X, Y, progress=False)
    np.testing.assert_allclose(d[:, 0], [0.5, 0.5], rtol=1e-12)
    assert np.all(pairwise_emd(X, progress=False) == 0.0)


def test_generation_metrics_with_emd_small_sets():
    rng = np.random.default_rng(13)
    S, R = slot_clouds(rng, [("s", "r"), ("r", "r"), ("s", "s"), ("r", "s")], p=32)
    res = generation_metrics(S, R, progress=False, emd=True)
    assert res["nna_emd"] == 50.0 and res["nna_cd"] == 50.0
    assert res["mmd_emd"] == res["mmd_emd_raw"] > 0


# ----------------------------------------------------------------------------- novelty
def test_novelty_finds_copied_training_shape():
    rng = np.random.default_rng(14)
    T = rand_clouds(rng, 6, 128)
    samples = np.stack([T[4][rng.permutation(128)], T[1] + np.float32(0.05)])
    nov = novelty(samples, T, progress=False)
    assert list(nov["indices"]) == [4, 1]
    assert nov["distances"][0] < 1e-7
    assert nov["distances"][1] == pytest.approx(cd_ref(samples[1], T[1]), rel=1e-4)


# ----------------------------------------------------------------------------- mesh quality
def test_mesh_quality_sphere_boxes_open_box():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    big = trimesh.creation.box(extents=(1, 1, 1))
    tiny = trimesh.creation.box(extents=(0.1, 0.1, 0.1))  # volume 1e-3 < 1 % of 1
    tiny.apply_translation((3, 0, 0))
    two = trimesh.util.concatenate([big, tiny])
    open_box = trimesh.creation.box()
    open_box.update_faces(np.arange(1, len(open_box.faces)))  # drop one triangle
    q = mesh_quality([sphere, two, open_box])
    assert q["components"] == [1, 2, 1]
    assert q["is_watertight"] == [True, True, False]
    assert q["floaters"] == [0, 1, 0]
    assert q["single_component"] == pytest.approx(200 / 3)
    assert q["watertight"] == pytest.approx(200 / 3)
    assert q["with_floaters"] == pytest.approx(100 / 3)
    assert q["mean_components"] == pytest.approx(4 / 3)
    c = mesh_components(two)
    assert c["size_kind"] == "volume"
    np.testing.assert_allclose(c["sizes"], [1.0, 1e-3])
    # a second box of equal size is not a floater
    twin = trimesh.util.concatenate([big, big.copy().apply_translation((3, 0, 0))])
    assert mesh_components(twin)["n_floaters"] == 0
    # a triangle soup (unmerged vertices) is judged by geometry
    soup = trimesh.Trimesh(sphere.triangles.reshape(-1, 3), np.arange(3 * len(sphere.faces)).reshape(-1, 3),
                           process=False)
    assert mesh_components(soup)["n_components"] == 1 and mesh_components(soup)["watertight"]
    # failed decodes are counted, not fatal
    q2 = mesh_quality([sphere, None])
    assert q2["n_empty"] == 1 and q2["components"] == [1, 0] and q2["watertight"] == 50.0


def _grid_cube_field(R: int = 40) -> np.ndarray:
    """A cube's distance field with values on a 1/(2R) lattice: the level 0 is hit on grid points."""
    g = (np.arange(R) - (R - 1) / 2.0) / R
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    field = np.maximum(np.abs(x), np.maximum(np.abs(y), np.abs(z))) - 10.5 / R
    return (np.round(field * R * 2) / (R * 2)).astype(np.float32)


def test_collapsed_faces_of_marching_cubes_are_not_components():
    """Where a field equals the level on a grid point, marching cubes puts two corners of a triangle on
    that point; merged, the face is a segment. Such faces used to count as a component each (a 256³
    chair read as 13 pieces); a closed surface with them is one watertight piece."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(_grid_cube_field(), level=0.0)
    mesh = trimesh.Trimesh(verts, faces, process=True)  # as any tool would mesh it (our decoder drops them)
    f = np.asarray(mesh.faces)
    assert collapsed_faces(f).any(), "the field must make collapsed faces for this test to mean anything"
    adj = np.asarray(mesh.face_adjacency)
    n_old, _ = connected_components(coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(len(f), len(f))))
    assert n_old > 1 and not mesh.is_watertight  # the old count: the collapsed faces as pieces of their own
    st = mesh_components(mesh)
    assert st["n_components"] == 1 and st["n_floaters"] == 0 and st["watertight"]
    # one collapsed face on a closed sphere: still one watertight piece
    sphere = trimesh.creation.icosphere(subdivisions=2)
    a, b = sphere.faces[0][:2]
    spiked = trimesh.Trimesh(sphere.vertices, np.vstack([sphere.faces, [[a, a, b]]]), process=False)
    assert mesh_components(spiked)["n_components"] == 1 and mesh_components(spiked)["watertight"]
    assert mesh_quality([spiked])["single_component"] == 100.0


def test_the_decoder_drops_collapsed_faces():
    """Decoded meshes carry no collapsed faces: written to a file, they read as one closed surface in
    any tool (trimesh's own `is_watertight` and component count, without our metric's clean-up)."""
    from spodify.encoder.decode import field_to_mesh

    mesh = field_to_mesh(_grid_cube_field(), 0.0)
    assert not collapsed_faces(mesh.faces).any()
    assert mesh.is_watertight and len(mesh.split(only_watertight=False)) == 1
    assert mesh.area == pytest.approx(6 * (21 / 40) ** 2, rel=0.05)  # the cube's surface, nothing lost


def test_an_empty_decode_counts_against_the_single_component_share():
    """A failed decode (None, or a mesh without faces) is a sample that is not one piece: 1 single of 4
    shapes is 25 %, not 1 of 2 decoded (50 %); the mean component count includes its 0."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    two = trimesh.util.concatenate([sphere, sphere.copy().apply_translation((5, 0, 0))])
    q = mesh_quality([sphere, None, two, trimesh.Trimesh()])
    assert q["n_empty"] == 2 and q["components"] == [1, 0, 2, 0]
    assert q["single_component"] == 25.0
    assert q["mean_components"] == 0.75
    assert q["watertight"] == 50.0


# ----------------------------------------------------------------------------- point clouds
def test_sample_surface_deterministic_on_surface_and_area_uniform():
    import point_cloud_utils as pcu

    mesh = trimesh.creation.icosphere(subdivisions=2)
    a = sample_surface(mesh, 2048, seed=3)
    assert a.shape == (2048, 3) and a.dtype == np.float32
    assert np.array_equal(a, sample_surface(mesh, 2048, seed=3))
    assert not np.array_equal(a, sample_surface(mesh, 2048, seed=4))
    d, _, _ = pcu.closest_points_on_mesh(a.astype(np.float64), np.asarray(mesh.vertices, np.float64),
                                         np.asarray(mesh.faces, np.int64))
    assert np.max(np.abs(d)) < 1e-6
    # two triangles with areas 1 : 3 -> a quarter of the points on the first
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [5, 0, 0], [8, 0, 0], [5, 2, 0]], float)
    two = trimesh.Trimesh(v, [[0, 1, 2], [3, 4, 5]], process=False)
    p = sample_surface(two, 40000, seed=0)
    assert np.mean(p[:, 0] < 2.5) == pytest.approx(0.25, abs=0.01)


def test_normalizations():
    rng = np.random.default_rng(15)
    pts = rng.random((3, 100, 3)) * np.array([4.0, 1.0, 2.0]) + 7.0
    c = normalize_unit_cube(pts)
    ext = c.max(axis=1) - c.min(axis=1)
    np.testing.assert_allclose(ext.max(axis=1), 1.0)
    np.testing.assert_allclose(0.5 * (c.max(axis=1) + c.min(axis=1)), 0.0, atol=1e-12)
    s = normalize_unit_sphere(pts)
    np.testing.assert_allclose(np.linalg.norm(s, axis=2).max(axis=1), 1.0)
    np.testing.assert_allclose(s.mean(axis=1), 0.0, atol=1e-12)
    sb = normalize_unit_sphere(pts[0], center="bbox", radius=0.5)
    assert np.linalg.norm(sb, axis=1).max() == pytest.approx(0.5)
    with pytest.raises(ValueError):
        normalize_unit_cube(np.ones((5, 3)))


def test_meshes_to_pointclouds():
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5)).apply_translation((5, 5, 5))
    sph = trimesh.creation.icosphere(subdivisions=2)
    pcs = meshes_to_pointclouds([box, sph, box], n_points=512, seed=1, progress=False)
    assert pcs.shape == (3, 512, 3) and pcs.dtype == np.float32
    assert np.abs(pcs).max() <= 0.5 + 1e-6
    # box normalised by its mesh bounding box: x spans exactly [-0.5, 0.5] on the faces
    assert pcs[0, :, 0].min() >= -0.5 - 1e-6 and pcs[0, :, 1].max() <= 0.25 + 1e-6
    again = meshes_to_pointclouds([box, sph, box], n_points=512, seed=1, progress=False)
    assert np.array_equal(pcs, again)
    assert not np.array_equal(pcs[0], pcs[2])  # per-index streams
    sp = meshes_to_pointclouds([sph], n_points=256, normalization="unit_sphere", progress=False)
    assert np.linalg.norm(sp[0], axis=1).max() == pytest.approx(1.0, rel=1e-6)
    raw = meshes_to_pointclouds([box], n_points=64, normalization=None, progress=False)
    assert raw[0, :, 0].min() >= 4.0 - 1e-5
    empty = trimesh.Trimesh()
    with pytest.raises(ValueError, match="index 1"):
        meshes_to_pointclouds([sph, None], n_points=8, progress=False)
    with pytest.raises(ValueError, match="index 2"):
        meshes_to_pointclouds([sph, sph, empty], n_points=8, progress=False)


def test_edge_use_counts_equal_the_unique_rows_count():
    """The int64-key edge count equals np.unique over the (a, b) rows, on closed, open and many-part meshes."""
    from spodify.metrics.mesh_quality import edge_use_counts

    box = trimesh.creation.box()
    open_sphere = trimesh.creation.icosphere(2)
    open_sphere.update_faces(np.arange(len(open_sphere.faces)) % 5 != 0)
    parts = trimesh.util.concatenate([trimesh.creation.icosphere(1).apply_translation([3 * i, 0, 0]) for i in range(4)])
    for mesh in (box, open_sphere, parts):
        e = mesh.edges_sorted
        _, inverse, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
        np.testing.assert_array_equal(edge_use_counts(e, len(mesh.vertices)), counts[inverse.ravel()])
    assert set(edge_use_counts(open_sphere.edges_sorted, len(open_sphere.vertices)).tolist()) == {1, 2}
