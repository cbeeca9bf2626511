"""Tests of the embedded procedural shape families."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from spodify.data.procedural import (
    AIRPLANE_ENGINES,
    AIRPLANE_TAILS,
    CHAIR_ARMS,
    CHAIR_BACKS,
    CHAIR_BASES,
    FAMILIES,
    PROCEDURAL_VERSION,
    TABLE_BASES,
    TABLE_TOPS,
    ProceduralError,
    generate_shape,
    shape_params,
)

N_VALID = 30
N_VARIANTS = 200


def test_api_constants() -> None:
    assert FAMILIES == ("chairs", "airplanes", "tables")
    assert isinstance(PROCEDURAL_VERSION, str) and PROCEDURAL_VERSION


@pytest.mark.parametrize("family", FAMILIES)
def test_deterministic(family: str) -> None:
    a, b = generate_shape(family, 3, seed=7), generate_shape(family, 3, seed=7)
    assert np.array_equal(a.vertices, b.vertices)
    assert np.array_equal(a.faces, b.faces)
    c = generate_shape(family, 4, seed=7)
    assert a.vertices.shape != c.vertices.shape or not np.allclose(a.vertices, c.vertices)
    d = generate_shape(family, 3, seed=8)
    assert a.vertices.shape != d.vertices.shape or not np.allclose(a.vertices, d.vertices)


@pytest.mark.parametrize("family", FAMILIES)
def test_params_independent_of_order(family: str) -> None:
    later = shape_params(family, 11)
    for i in range(11):
        shape_params(family, i)
    assert shape_params(family, 11) == later
    assert shape_params(family, 11) != shape_params(family, 12)


@pytest.mark.parametrize("family", FAMILIES)
def test_params_json_and_variant(family: str) -> None:
    p = shape_params(family, 0)
    assert json.loads(json.dumps(p)) == p
    assert isinstance(p["variant"], str) and "/" in p["variant"]
    for v in p.values():
        assert isinstance(v, (int, float, str)) and not isinstance(v, np.generic)


@pytest.mark.parametrize("family", FAMILIES)
def test_watertight_oriented(family: str) -> None:
    for i in range(N_VALID):
        m = generate_shape(family, i)
        assert isinstance(m, trimesh.Trimesh)
        assert m.is_watertight, (family, i)
        assert m.is_winding_consistent, (family, i)
        assert m.volume > 0, (family, i)
        assert m.body_count == 1, (family, i)
        assert len(m.faces) < 20_000, (family, i)


@pytest.mark.parametrize("family", FAMILIES)
def test_bounded_size_and_frame(family: str) -> None:
    for i in range(N_VALID):
        ext = generate_shape(family, i).extents
        assert ext.max() == pytest.approx(1.0, abs=1e-6)
        assert ext.min() > 0.05, (family, i, ext)


def test_chair_is_upright() -> None:
    # chairs stand on their legs: taller than deep, seat mass in the middle band
    for i in range(10):
        ext = generate_shape("chairs", i).extents
        assert ext[1] >= 0.7 * max(ext[0], ext[2]), (i, ext)


def test_airplane_is_long_and_flat() -> None:
    for i in range(10):
        ext = generate_shape("airplanes", i).extents
        assert ext[1] < min(ext[0], ext[2]), (i, ext)


def test_all_chair_variants_appear() -> None:
    ps = [shape_params("chairs", i) for i in range(N_VARIANTS)]
    assert {p["base"] for p in ps} == set(CHAIR_BASES)
    assert {p["arms"] for p in ps} == set(CHAIR_ARMS)
    assert {p["back"] for p in ps} == set(CHAIR_BACKS)
    assert {p["foot"] for p in ps if p["base"] == "pedestal"} == {"star", "disc"}
    assert {p["variant"] for p in ps} == {
        f"{b}/{a}/{k}" for b in CHAIR_BASES for a in CHAIR_ARMS for k in CHAIR_BACKS
    }


def test_all_airplane_variants_appear() -> None:
    ps = [shape_params("airplanes", i) for i in range(N_VARIANTS)]
    assert {p["tail"] for p in ps} == set(AIRPLANE_TAILS)
    assert {p["engines"] for p in ps} == set(AIRPLANE_ENGINES) == {0, 2, 4}
    assert {p["variant"] for p in ps} == {f"{t}/{e}_engines" for t in AIRPLANE_TAILS for e in AIRPLANE_ENGINES}


def test_all_table_variants_appear() -> None:
    ps = [shape_params("tables", i) for i in range(N_VARIANTS)]
    assert {p["base"] for p in ps} == set(TABLE_BASES)
    assert {p["top"] for p in ps} == set(TABLE_TOPS)
    assert {p["variant"] for p in ps} == {f"{b}/{t}" for b in TABLE_BASES for t in TABLE_TOPS}
    assert {p["foot"] for p in ps if p["base"] == "pedestal"} == {"star", "disc"}
    assert {p["apron"] for p in ps if p["base"] == "four_legs"} == {True, False}


def test_table_top_is_highest_flat_and_thin() -> None:
    """A table's top is the highest part, horizontal, covers most of the footprint, and is thin
    (a few percent of the longest side): the thin parts the family is there to stress."""
    for i in range(40):
        m = generate_shape("tables", i)
        p = shape_params("tables", i)
        ext = m.extents
        y_top = m.bounds[1, 1]
        up = (m.face_normals[:, 1] > 0.99) & (np.abs(m.triangles_center[:, 1] - y_top) < 1e-6)
        footprint = ext[0] * ext[2]
        share = m.area_faces[up].sum() / footprint
        assert share > (0.7 if p["top"] == "rectangular" else 0.6), (i, p["variant"], share)  # a disc fills π/4 of its square
        scale = 1.0 / max(2 * p["top_radius"] if p["top"] == "round" else p["top_width"], p["height"])
        assert p["top_thickness"] * scale < 0.09, (i, p["top_thickness"] * scale)  # at most 0.06 m on a 0.7 m disc
        # the top's width (or diameter) sets the scale, and nothing reaches above it or beyond its edge
        assert ext[1] == pytest.approx(p["height"] * scale, rel=1e-6), (i, ext, p["height"] * scale)


@pytest.mark.parametrize("family", FAMILIES)
def test_every_variant_builds(family: str) -> None:
    seen: dict[str, int] = {}
    for i in range(N_VARIANTS):
        seen.setdefault(shape_params(family, i)["variant"], i)
    for variant, i in seen.items():
        m = generate_shape(family, i)
        assert m.is_watertight and m.volume > 0 and m.body_count == 1, (variant, i)


@pytest.mark.parametrize("bad", ["lamps", "Chairs", "table", ""])
def test_unknown_family_raises(bad: str) -> None:
    with pytest.raises(ValueError, match="family"):
        shape_params(bad, 0)
    with pytest.raises(ValueError, match=repr(bad)):
        generate_shape(bad, 0)


def test_negative_index_raises() -> None:
    with pytest.raises(ValueError):
        shape_params("chairs", -1)


# The embedded data sets as `data=chairs` / `data=airplanes` generate them (num_shapes in conf/data/).
EMBEDDED_COUNTS = {"chairs": 1000, "airplanes": 300, "tables": 300}


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.slow
def test_embedded_data_set_builds_completely(family: str) -> None:
    """Every shape of the embedded data set builds (all variants included): a manifold3d
    release that changes its API (4.0 renamed circular_segments) fails here, not in a run
    that silently drops shapes."""
    n = EMBEDDED_COUNTS[family]
    variants: set[str] = set()
    for i in range(n):
        m = generate_shape(family, i)  # raises ProceduralError naming family, index and cause
        assert len(m.faces) > 0 and m.volume > 0, (family, i)
        variants.add(shape_params(family, i)["variant"])
    expected = {"chairs": 12, "airplanes": len(AIRPLANE_TAILS) * len(AIRPLANE_ENGINES), "tables": len(TABLE_BASES) * len(TABLE_TOPS)}[family]
    assert len(variants) == expected


def test_generation_failure_names_family_index_and_cause(monkeypatch: pytest.MonkeyPatch) -> None:
    import pickle

    from spodify.data import procedural

    def broken(p):
        raise TypeError("cylinder(): incompatible function arguments")

    monkeypatch.setattr(procedural, "_chair", broken)
    with pytest.raises(ProceduralError, match=r"chairs\[5\] \(seed 2\).*TypeError: cylinder\(\)") as info:
        generate_shape("chairs", 5, seed=2)
    err = info.value
    assert (err.family, err.index, err.seed) == ("chairs", 5, 2)
    again = pickle.loads(pickle.dumps(err))  # crosses worker processes intact
    assert str(again) == str(err) and again.index == 5


@pytest.mark.parametrize("workers", [0, 2])
def test_encoder_stops_on_a_generator_bug(monkeypatch: pytest.MonkeyPatch, tmp_path, workers: int) -> None:
    """A shape our generator cannot build stops the encoder (in-process and from worker
    processes); it is never recorded as a failed mesh and skipped."""
    from spodify.config import EncoderConfig
    from spodify.data import procedural
    from spodify.data.sources import ShapeSource
    from spodify.encoder.encode import encoder_settings
    from spodify.encoder.store import CoefficientStore
    from spodify.pipeline.prepare import encode_sources

    real = procedural._chair

    def broken_for_three(p):
        if p["seat_width"] == shape_params("chairs", 3)["seat_width"]:
            raise TypeError("simulated API break")
        return real(p)

    monkeypatch.setattr(procedural, "_chair", broken_for_three)
    store = CoefficientStore(tmp_path, encoder_settings(EncoderConfig(resolution=16)))
    sources = [ShapeSource(id=f"chairs_{i:05d}", family="chairs", index=i) for i in range(5)]
    with pytest.raises(ProceduralError, match=r"chairs\[3\].*simulated API break"):
        encode_sources(sources, store, workers=workers, progress=False)
    assert not list(Path(tmp_path).rglob("*failure*")), "a generator bug must not be cached as a mesh failure"


# Volume and area of the first shapes, measured on manifold3d 3.5.5 and 4.0.0 (they agree to
# 1.1e-7 relative; 4.0 triangulates with fewer vertices, the surface is the same). A generator or
# manifold3d change that moves the embedded data set fails here.
KNOWN_SHAPES = {
    "chairs": ([0.04184024, 0.02711868, 0.02609544, 0.02942674, 0.02553877], [2.044072, 1.67731, 1.714227, 1.78816, 1.672499]),
    "airplanes": ([0.004757664, 0.008462462, 0.01006282, 0.004514685, 0.007590873], [0.4528596, 0.6204109, 0.5556613, 0.4210258, 0.4965387]),
    "tables": ([0.04981327, 0.04585733, 0.01698957, 0.03590947, 0.01512935], [2.758358, 2.309224, 1.076734, 2.480688, 1.260589]),
}


@pytest.mark.parametrize("family", FAMILIES)
def test_shapes_equal_the_recorded_ones(family: str) -> None:
    volumes, areas = KNOWN_SHAPES[family]
    for i, (vol, area) in enumerate(zip(volumes, areas)):
        m = generate_shape(family, i)
        assert m.volume == pytest.approx(vol, rel=1e-6), (family, i)
        assert m.area == pytest.approx(area, rel=1e-6), (family, i)


@pytest.mark.parametrize("family", FAMILIES)
def test_volumes_agree_with_an_independent_inside_count(family: str) -> None:
    """The volumes pinned above are mesh.volume, the divergence-theorem sum over the faces: here they
    are checked against something the mesh code does not compute — the share of uniform points in
    the bounding box that the generalised winding number puts inside (point-cloud-utils), which
    holes, inverted or doubled faces and failed unions would all move. 60 000 points: 3 standard
    errors are 1–3 % of these volumes."""
    from spodify.encoder.sdf import winding_number

    rng = np.random.default_rng(0)
    for i in range(3):
        m = generate_shape(family, i)
        lo, hi = m.bounds
        pts = rng.uniform(lo, hi, size=(60_000, 3))
        inside = winding_number(m.vertices, m.faces, pts) > 0.5
        box = float(np.prod(hi - lo))
        p = inside.mean()
        mc, se = p * box, box * np.sqrt(p * (1 - p) / len(pts))
        assert abs(mc - m.volume) < 3 * se + 1e-9, (family, i, mc, m.volume, se)
        assert abs(m.volume - KNOWN_SHAPES[family][0][i]) < 3 * se  # the pin is that volume, within the same error
