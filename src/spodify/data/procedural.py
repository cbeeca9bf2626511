"""Embedded procedural shape families: chairs, airplanes and tables built from primitives.

Every shape is a deterministic function of ``(family, index, seed)``: its
parameters are drawn from ``numpy.random.default_rng([seed, family_code, index])``,
so shape ``i`` does not depend on how many shapes are generated or in which
order. The primitives are united with manifold3d, which guarantees a single
watertight, consistently oriented (outward normals, positive volume) mesh.

Frame: y up. Chairs face +z (the back is at -z); airplanes fly towards +x with
the wings spanning z; tables stand on the floor (y = 0) with their top at the highest y, the
long side of a rectangular top along x. Tables are the family with thin parts: a top a few
percent of its width thick, slender legs, a pedestal's column, a trestle's stretcher. Each output is centred on its bounding-box centre and
scaled so that its longest bounding-box side is exactly 1.
"""

from __future__ import annotations

import math
import zlib
from typing import Any

import manifold3d
import numpy as np
import trimesh

from spodify.config import FAMILIES  # the choices, defined once

__all__ = [
    "FAMILIES",
    "PROCEDURAL_VERSION",
    "CHAIR_BASES",
    "CHAIR_ARMS",
    "CHAIR_BACKS",
    "PEDESTAL_FEET",
    "AIRPLANE_TAILS",
    "AIRPLANE_ENGINES",
    "TABLE_BASES",
    "TABLE_TOPS",
    "shape_params",
    "generate_shape",
    "ProceduralError",
]

PROCEDURAL_VERSION: str = "1"

CHAIR_BASES: tuple[str, ...] = ("four_legs", "pedestal", "sled")
CHAIR_ARMS: tuple[str, ...] = ("arms", "no_arms")
CHAIR_BACKS: tuple[str, ...] = ("solid", "slatted")
PEDESTAL_FEET: tuple[str, ...] = ("star", "disc")
AIRPLANE_TAILS: tuple[str, ...] = ("conventional", "t_tail", "twin_fin", "v_tail")
AIRPLANE_ENGINES: tuple[int, ...] = (0, 2, 4)
TABLE_BASES: tuple[str, ...] = ("four_legs", "pedestal", "trestle")
TABLE_TOPS: tuple[str, ...] = ("rectangular", "round")

_Mf = manifold3d.Manifold
_SEG = 24  # circular segments of round parts


def _segments_keyword() -> str:
    """Name of the circle-resolution argument of ``cylinder``/``revolve``.

    manifold3d 4 renamed ``circular_segments=`` (2.x, 3.x) to ``quality=``, which
    still takes the segment count as an int. Detected once by calling the new
    form; both produce the same vertices for the same count.
    """
    try:
        _Mf.cylinder(1.0, 1.0, quality=3)
    except TypeError:
        return "circular_segments"
    return "quality"


_SEG_KW = _segments_keyword()


def _cylinder(height: float, radius_low: float, radius_high: float = -1.0, segments: int = _SEG) -> _Mf:
    """``Manifold.cylinder`` along +z from z = 0, on manifold3d 3.x and 4.x alike."""
    return _Mf.cylinder(height, radius_low, radius_high, **{_SEG_KW: segments})


def _revolve(section: manifold3d.CrossSection, segments: int) -> _Mf:
    """``Manifold.revolve`` around +z, on manifold3d 3.x and 4.x alike."""
    return _Mf.revolve(section, **{_SEG_KW: segments})


# --------------------------------------------------------------------------- #
# parameters
# --------------------------------------------------------------------------- #
def _family_code(family: str) -> int:
    """Stable integer code of a family name (independent of FAMILIES order)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown procedural family {family!r}; expected one of {FAMILIES}")
    return zlib.crc32(family.encode("utf-8"))


def _rng(family: str, index: int, seed: int) -> np.random.Generator:
    code = _family_code(family)
    if int(index) < 0 or int(seed) < 0:
        raise ValueError(f"index and seed must be non-negative, got index={index}, seed={seed}")
    return np.random.default_rng([int(seed), code, int(index)])


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _chair_params(rng: np.random.Generator) -> dict[str, Any]:
    """Chair parameters in metres / degrees (before the final unit scaling)."""
    base = str(rng.choice(CHAIR_BASES))
    arms = str(rng.choice(CHAIR_ARMS))
    back = str(rng.choice(CHAIR_BACKS))
    p: dict[str, Any] = {
        "variant": f"{base}/{arms}/{back}",
        "base": base,
        "arms": arms,
        "back": back,
        "seat_width": _u(rng, 0.40, 0.60),
        "seat_depth": _u(rng, 0.38, 0.55),
        "seat_height": _u(rng, 0.38, 0.52),
        "seat_thickness": _u(rng, 0.03, 0.07),
        "back_height": _u(rng, 0.30, 0.60),
        "back_tilt_deg": _u(rng, 0.0, 20.0),
        "back_thickness": _u(rng, 0.025, 0.05),
        "leg_thickness": _u(rng, 0.03, 0.06),
        "leg_inset": _u(rng, 0.0, 0.03),
        "n_slats": int(rng.integers(3, 7)),
        "slat_width": _u(rng, 0.025, 0.05),
        "post_width": _u(rng, 0.035, 0.06),
        "top_rail_height": _u(rng, 0.05, 0.12),
        "arm_height": _u(rng, 0.18, 0.28),
        "arm_width": _u(rng, 0.04, 0.07),
        "arm_thickness": _u(rng, 0.025, 0.045),
        "foot": str(rng.choice(PEDESTAL_FEET)),
        "column_radius": _u(rng, 0.025, 0.05),
        "n_spokes": int(rng.integers(4, 6)),
        "spoke_length": _u(rng, 0.25, 0.35),
        "disc_radius": _u(rng, 0.20, 0.30),
        "disc_thickness": _u(rng, 0.02, 0.04),
        "runner_overhang": _u(rng, 0.0, 0.08),
    }
    return p


def _airplane_params(rng: np.random.Generator) -> dict[str, Any]:
    """Airplane parameters in fuselage-length units / degrees."""
    tail = str(rng.choice(AIRPLANE_TAILS))
    engines = int(rng.choice(AIRPLANE_ENGINES))
    p: dict[str, Any] = {
        "variant": f"{tail}/{engines}_engines",
        "tail": tail,
        "engines": engines,
        "fuselage_length": 1.0,
        "fuselage_radius": _u(rng, 0.04, 0.075),
        "nose_fraction": _u(rng, 0.08, 0.18),
        "tail_fraction": _u(rng, 0.22, 0.35),
        "tail_end_ratio": _u(rng, 0.15, 0.35),
        "tail_upsweep": _u(rng, 0.2, 0.7),
        "wing_span": _u(rng, 0.75, 1.25),
        "wing_root_chord": _u(rng, 0.14, 0.26),
        "wing_taper": _u(rng, 0.25, 0.6),
        "wing_sweep_deg": _u(rng, 0.0, 38.0),
        "wing_dihedral_deg": _u(rng, 0.0, 7.0),
        "wing_position": _u(rng, 0.42, 0.58),
        "wing_height": _u(rng, -0.55, 0.35),
        "wing_thickness": _u(rng, 0.10, 0.16),
        "htail_span": _u(rng, 0.25, 0.40),
        "htail_chord": _u(rng, 0.07, 0.12),
        "vtail_height": _u(rng, 0.12, 0.20),
        "vtail_chord": _u(rng, 0.10, 0.16),
        "tail_sweep_deg": _u(rng, 15.0, 40.0),
        "v_tail_angle_deg": _u(rng, 35.0, 55.0),
        "engine_radius": _u(rng, 0.35, 0.55),
        "engine_length": _u(rng, 0.08, 0.14),
        "engine_station": _u(rng, 0.28, 0.40),
        "outer_engine_station": _u(rng, 0.55, 0.70),
    }
    return p


def _table_params(rng: np.random.Generator) -> dict[str, Any]:
    """Table parameters in metres (before the final unit scaling). Thin on purpose: the top is
    3–6 cm thick on a 0.7–1.6 m top, legs 3.5–6.5 cm (1–3 voxels at 64³)."""
    base = str(rng.choice(TABLE_BASES))
    top = str(rng.choice(TABLE_TOPS))
    p: dict[str, Any] = {
        "variant": f"{base}/{top}",
        "base": base,
        "top": top,
        "height": _u(rng, 0.55, 0.78),
        "top_width": _u(rng, 0.90, 1.60),  # x, rectangular
        "top_depth": _u(rng, 0.55, 0.90),  # z, rectangular
        "top_radius": _u(rng, 0.35, 0.60),  # round
        "top_thickness": _u(rng, 0.03, 0.06),
        "leg_thickness": _u(rng, 0.035, 0.065),
        "leg_inset": _u(rng, 0.02, 0.10),
        "round_legs": bool(rng.random() < 0.5),
        "apron": bool(rng.random() < 0.5),
        "apron_height": _u(rng, 0.05, 0.10),
        "apron_thickness": _u(rng, 0.015, 0.03),
        "column_radius": _u(rng, 0.03, 0.07),
        "foot": str(rng.choice(PEDESTAL_FEET)),
        "n_spokes": int(rng.integers(3, 5)),
        "spoke_length": _u(rng, 0.25, 0.40),
        "disc_radius": _u(rng, 0.22, 0.35),
        "disc_thickness": _u(rng, 0.02, 0.04),
        "trestle_inset": _u(rng, 0.08, 0.20),
        "trestle_width": _u(rng, 0.04, 0.10),
        "foot_length_ratio": _u(rng, 0.60, 0.90),
        "stretcher_height": _u(rng, 0.12, 0.30),
    }
    return p


_PARAMS = {"chairs": _chair_params, "airplanes": _airplane_params, "tables": _table_params}


def shape_params(family: str, index: int, seed: int = 0) -> dict[str, Any]:
    """Randomised parameters of shape ``index`` of ``family`` (plain JSON types).

    Always has ``"family"``, ``"index"``, ``"seed"`` and ``"variant"`` (the
    discrete type, e.g. ``"pedestal/arms/slatted"``, ``"t_tail/4_engines"`` or ``"trestle/round"``).
    """
    rng = _rng(family, index, seed)
    p = _PARAMS[family](rng)
    return {"family": family, "index": int(index), "seed": int(seed), **p}


# --------------------------------------------------------------------------- #
# primitives
# --------------------------------------------------------------------------- #
def _box(size: tuple[float, float, float], center: tuple[float, float, float]) -> _Mf:
    """Axis-aligned box of ``size`` (x, y, z) centred at ``center``."""
    return _Mf.cube(size, center=True).translate(center)


def _affine(m: _Mf, rot: np.ndarray, t: np.ndarray | tuple[float, float, float]) -> _Mf:
    """Apply ``x -> rot @ x + t`` (``rot`` a proper 3x3 rotation)."""
    mat = np.hstack([np.asarray(rot, float), np.asarray(t, float).reshape(3, 1)])
    return m.transform(mat)


def _rot_x(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# maps the +z axis (manifold's cylinder/revolve axis) to +y / +x
_Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_Z_TO_X = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def _cyl_y(radius: float, y0: float, y1: float, x: float = 0.0, z: float = 0.0) -> _Mf:
    """Vertical cylinder from height ``y0`` to ``y1`` at (x, z)."""
    c = _cylinder(y1 - y0, radius)
    return _affine(c, _Z_TO_Y, (x, y0, z))


def _rod(p0: np.ndarray, p1: np.ndarray, radius: float) -> _Mf:
    """Cylinder of ``radius`` from point ``p0`` to ``p1`` (flat ends)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    length = float(np.linalg.norm(d))
    w = d / length
    a = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(w, a)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    rot = np.column_stack([u, v, w])
    return _affine(_cylinder(length, radius, segments=16), rot, p0)


def _panel(
    root: np.ndarray,
    root_chord: float,
    root_thick: float,
    tip: np.ndarray,
    tip_chord: float,
    tip_thick: float,
    thick_dir: np.ndarray,
    n: int = 20,
) -> _Mf:
    """Tapered lifting surface: convex hull of a root and a tip ellipse.

    Each ellipse has its chord along x and its thickness along ``thick_dir``
    (a unit vector orthogonal to x), centred on ``root`` / ``tip``.
    """
    phi = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    ex = np.array([1.0, 0.0, 0.0])
    td = np.asarray(thick_dir, float)
    td = td / np.linalg.norm(td)

    def ring(c: np.ndarray, chord: float, thick: float) -> np.ndarray:
        return (
            np.asarray(c, float)[None]
            + np.cos(phi)[:, None] * (0.5 * chord) * ex
            + np.sin(phi)[:, None] * (0.5 * thick) * td
        )

    pts = np.vstack([ring(root, root_chord, root_thick), ring(tip, tip_chord, tip_thick)])
    return _Mf.hull_points(pts)


def _union(parts: list[_Mf]) -> _Mf:
    return _Mf.batch_boolean(parts, manifold3d.OpType.Add)


# --------------------------------------------------------------------------- #
# chairs
# --------------------------------------------------------------------------- #
def _chair_back(p: dict[str, Any]) -> list[_Mf]:
    """Backrest parts: built upright with its bottom at the seat top, then tilted."""
    w, d, h, t = p["seat_width"], p["seat_depth"], p["seat_height"], p["seat_thickness"]
    bh, bt = p["back_height"], p["back_thickness"]
    local: list[_Mf] = []
    # local frame: y from -t (inside the seat) to bh, z from 0 (rear face) to bt
    if p["back"] == "solid":
        local.append(_box((w, bh + t, bt), (0.0, 0.5 * (bh - t), 0.5 * bt)))
    else:
        pw, rh, sw, ns = p["post_width"], p["top_rail_height"], p["slat_width"], p["n_slats"]
        for sx in (-1.0, 1.0):
            local.append(_box((pw, bh + t, bt), (sx * 0.5 * (w - pw), 0.5 * (bh - t), 0.5 * bt)))
        local.append(_box((w, rh, bt), (0.0, bh - 0.5 * rh, 0.5 * bt)))
        inner = w - 2.0 * pw
        sw = min(sw, 0.8 * inner / ns)
        slat_t = 0.6 * bt
        for k in range(ns):
            x = -0.5 * inner + (k + 0.5) * inner / ns
            local.append(_box((sw, bh + t - 0.5 * rh, slat_t), (x, 0.5 * (bh - t - 0.5 * rh), 0.5 * bt)))
    rot = _rot_x(-p["back_tilt_deg"])  # leans the top towards -z
    return [_affine(m, rot, (0.0, h, -0.5 * d)) for m in local]


def _chair_base(p: dict[str, Any]) -> list[_Mf]:
    """Legs, pedestal or sled runners from the floor (y=0) into the seat."""
    w, d, h, t = p["seat_width"], p["seat_depth"], p["seat_height"], p["seat_thickness"]
    lt = p["leg_thickness"]
    top = h - 0.5 * t  # legs end half-way into the seat
    parts: list[_Mf] = []
    if p["base"] == "four_legs":
        ins = p["leg_inset"]
        for sx in (-1.0, 1.0):
            for sz in (-1.0, 1.0):
                c = (sx * (0.5 * w - 0.5 * lt - ins), 0.5 * top, sz * (0.5 * d - 0.5 * lt - ins))
                parts.append(_box((lt, top, lt), c))
    elif p["base"] == "pedestal":
        cr = p["column_radius"]
        if p["foot"] == "disc":
            ft = p["disc_thickness"]
            parts.append(_cyl_y(p["disc_radius"], 0.0, ft))
            parts.append(_cyl_y(cr, 0.5 * ft, top))
        else:
            sl, sh = p["spoke_length"], 0.035
            caster = 0.03
            parts.append(_cyl_y(1.6 * cr, caster, caster + sh * 1.4))
            parts.append(_cyl_y(cr, caster + 0.5 * sh, top))
            for k in range(p["n_spokes"]):
                ang = 2.0 * math.pi * k / p["n_spokes"]
                spoke = _box((sl, sh, 0.045), (0.5 * sl, caster + 0.5 * sh, 0.0))
                rot = np.array(
                    [[math.cos(ang), 0.0, math.sin(ang)], [0.0, 1.0, 0.0], [-math.sin(ang), 0.0, math.cos(ang)]]
                )
                parts.append(_affine(spoke, rot, (0.0, 0.0, 0.0)))
                ex, ez = (sl - 0.02) * math.cos(ang), -(sl - 0.02) * math.sin(ang)
                parts.append(_cyl_y(0.022, 0.0, caster + 0.5 * sh, ex, ez))
        parts.append(_cyl_y(min(0.5 * min(w, d), 3.0 * cr), top - 0.02, top))  # mount plate
    else:  # sled: two tubular runners
        r = 0.5 * lt
        zf = 0.5 * d - r + p["runner_overhang"]
        zb = -0.5 * d + r
        zp = 0.5 * d - 2.0 * r
        for sx in (-1.0, 1.0):
            x = sx * (0.5 * w - r)
            a, b = np.array([x, r, zb - p["runner_overhang"]]), np.array([x, r, zf])
            parts.append(_rod(a, b, r))
            for z in (zb, zp):
                parts.append(_rod(np.array([x, r, z]), np.array([x, top, z]), r))
                parts.append(_Mf.sphere(r, 16).translate((x, r, z)))
            for q in (a, b):
                parts.append(_Mf.sphere(r, 16).translate(tuple(q)))
    return parts


def _chair_arms(p: dict[str, Any]) -> list[_Mf]:
    """Two armrests on front posts, reaching back into the backrest."""
    w, d, h = p["seat_width"], p["seat_depth"], p["seat_height"]
    ah, aw, at = p["arm_height"], p["arm_width"], p["arm_thickness"]
    tilt = math.radians(p["back_tilt_deg"])
    z_rear = -0.5 * d - ah * math.tan(tilt) + 0.5 * p["back_thickness"]
    z_front = 0.5 * d - 0.01
    y = h + ah
    parts: list[_Mf] = []
    for sx in (-1.0, 1.0):
        x = sx * 0.5 * (w - aw)
        parts.append(_box((aw, at, z_front - z_rear), (x, y - 0.5 * at, 0.5 * (z_front + z_rear))))
        post = 0.8 * aw
        parts.append(_box((post, ah, post), (x, h + 0.5 * ah - 0.01, z_front - 0.5 * aw)))
    return parts


def _chair(p: dict[str, Any]) -> _Mf:
    w, d, h, t = p["seat_width"], p["seat_depth"], p["seat_height"], p["seat_thickness"]
    parts = [_box((w, t, d), (0.0, h - 0.5 * t, 0.0))]
    parts += _chair_base(p)
    parts += _chair_back(p)
    if p["arms"] == "arms":
        parts += _chair_arms(p)
    return _union(parts)


# --------------------------------------------------------------------------- #
# airplanes
# --------------------------------------------------------------------------- #
def _fuselage_radius(p: dict[str, Any], s: np.ndarray) -> np.ndarray:
    """Fuselage radius at axial position ``s`` (0 = tail end, L = nose tip)."""
    L, r = p["fuselage_length"], p["fuselage_radius"]
    nl, tl = p["nose_fraction"] * L, p["tail_fraction"] * L
    s = np.asarray(s, float)
    out = np.full_like(s, r)
    tail = s < tl
    out[tail] = r * (p["tail_end_ratio"] + (1.0 - p["tail_end_ratio"]) * (s[tail] / tl) ** 0.8)
    nose = s > L - nl
    u = (L - s[nose]) / nl  # 0 at tip, 1 at nose root
    out[nose] = r * np.sqrt(np.clip(1.0 - (1.0 - u) ** 2, 0.0, 1.0))
    return out


def _fuselage_lift(p: dict[str, Any], s: np.ndarray) -> np.ndarray:
    """Upward shift of the fuselage axis at ``s`` (tail upsweep)."""
    L, r = p["fuselage_length"], p["fuselage_radius"]
    tl = p["tail_fraction"] * L
    u = np.clip((tl - np.asarray(s, float)) / tl, 0.0, 1.0)
    return p["tail_upsweep"] * r * u**2


def _fuselage(p: dict[str, Any]) -> _Mf:
    """Revolved fuselage along +x (tail at x=0, nose at x=L) with an upswept tail."""
    L = p["fuselage_length"]
    s = np.concatenate([np.linspace(0.0, L * p["tail_fraction"], 10), np.linspace(0.4 * L, L, 24)])
    s = np.unique(s)
    rad = _fuselage_radius(p, s)
    rad[-1] = 0.0
    prof = np.column_stack([rad, s])
    prof = np.vstack([[0.0, 0.0], prof])  # close along the axis
    m = _revolve(manifold3d.CrossSection([prof]), segments=32)
    m = _affine(m, _Z_TO_X, (0.0, 0.0, 0.0))

    def lift(v: np.ndarray) -> np.ndarray:
        v = np.array(v, float, copy=True)
        v[:, 1] += _fuselage_lift(p, v[:, 0])
        return v

    return m.warp_batch(lift)


def _axis_y(p: dict[str, Any], x: float) -> float:
    return float(_fuselage_lift(p, np.array([x]))[0])


def _wings(p: dict[str, Any]) -> tuple[list[_Mf], dict[str, Any]]:
    """Two main wing halves; returns the parts and the wing geometry for engines."""
    L, r = p["fuselage_length"], p["fuselage_radius"]
    half = 0.5 * p["wing_span"]
    cr = p["wing_root_chord"]
    ct = cr * p["wing_taper"]
    xr = p["wing_position"] * L  # root chord centre
    yr = p["wing_height"] * r
    tr, tt = p["wing_thickness"] * cr, p["wing_thickness"] * ct
    tr = min(tr, 0.9 * (r - abs(yr)) * 2.0)
    sweep = math.tan(math.radians(p["wing_sweep_deg"]))
    xt = xr + 0.5 * cr - half * sweep - 0.5 * ct  # leading edge sweeps back
    yt = yr + half * math.tan(math.radians(p["wing_dihedral_deg"]))
    parts = []
    for sz in (-1.0, 1.0):
        root = np.array([xr, yr, -sz * 0.01])
        tip = np.array([xt, yt, sz * half])
        parts.append(_panel(root, cr, tr, tip, ct, tt, np.array([0.0, 1.0, 0.0])))
    geo = {"xr": xr, "yr": yr, "cr": cr, "tr": tr, "xt": xt, "yt": yt, "ct": ct, "tt": tt, "half": half}
    return parts, geo


def _engines(p: dict[str, Any], geo: dict[str, Any]) -> list[_Mf]:
    """Nacelles hung under the wings on pylons."""
    n = p["engines"]
    if n == 0:
        return []
    stations = [p["engine_station"]] if n == 2 else [p["engine_station"], p["outer_engine_station"]]
    re_ = p["engine_radius"] * p["fuselage_radius"]
    le = p["engine_length"]
    parts: list[_Mf] = []
    for f in stations:
        chord = geo["cr"] + f * (geo["ct"] - geo["cr"])
        xc = geo["xr"] + f * (geo["xt"] - geo["xr"])
        yc = geo["yr"] + f * (geo["yt"] - geo["yr"])
        thick = geo["tr"] + f * (geo["tt"] - geo["tr"])
        x_le = xc + 0.5 * chord
        ye = yc - 0.5 * thick - 0.35 * re_ - re_
        x_back = x_le + 0.35 * le - le
        for sz in (-1.0, 1.0):
            z = sz * f * geo["half"]
            nac = _cylinder(le, 0.7 * re_, re_)  # wide intake at the front
            parts.append(_affine(nac, _Z_TO_X, (x_back, ye, z)))
            pyl_c = 0.6 * le
            xp = x_back + 0.5 * le
            parts.append(
                _panel(
                    np.array([xp, ye + 0.5 * re_, z]), pyl_c, 0.25 * re_,
                    np.array([xc, yc, z]), min(pyl_c, 0.8 * chord), 0.25 * re_,
                    np.array([0.0, 0.0, 1.0]),
                )
            )
    return parts


_TIP = 0.55  # tip chord / root chord of tail surfaces
_REL_T = 0.12  # thickness / chord of tail surfaces


def _tail_root_x(p: dict[str, Any], chord: float, reach: float) -> float:
    """Root-chord centre x of a tail surface whose tip trailing edge ends near the tail end.

    ``reach``: distance from root to tip along the span (its sweep moves the tip back).
    """
    L = p["fuselage_length"]
    sweep = math.tan(math.radians(p["tail_sweep_deg"]))
    root_le = max(chord + 0.01 * L, reach * sweep + _TIP * chord - 0.03 * L)
    return root_le - 0.5 * chord


def _tail_surface(p: dict[str, Any], root: np.ndarray, chord: float, span_dir: np.ndarray,
                  reach: float, thick_dir: np.ndarray) -> _Mf:
    """Swept, tapered tail surface from ``root`` (chord centre) along ``span_dir`` for ``reach``."""
    sweep = math.tan(math.radians(p["tail_sweep_deg"]))
    tip = np.asarray(root, float) + reach * np.asarray(span_dir, float)
    tip[0] = root[0] + 0.5 * chord - reach * sweep - 0.5 * _TIP * chord  # leading edge sweeps back
    return _panel(root, chord, _REL_T * chord, tip, _TIP * chord, _REL_T * _TIP * chord, thick_dir)


def _stabiliser(p: dict[str, Any], x0: float, y0: float, half_span: float, chord: float,
                dihedral_deg: float = 0.0) -> list[_Mf]:
    """Left and right horizontal stabiliser halves rooted at (x0, y0, 0)."""
    a = math.radians(dihedral_deg)
    out = []
    for sz in (-1.0, 1.0):
        d = np.array([0.0, math.tan(a), sz])  # unit z-extent per unit reach
        td = np.array([0.0, math.cos(a), -sz * math.sin(a)])
        out.append(_tail_surface(p, np.array([x0, y0, -sz * 0.005]), chord, d, half_span, td))
    return out


def _tail(p: dict[str, Any]) -> list[_Mf]:
    """Empennage of the chosen tail type, rooted in the tail cone."""
    r = p["fuselage_radius"]
    hs, hc = 0.5 * p["htail_span"], p["htail_chord"]
    vh, vc = p["vtail_height"], p["vtail_chord"]
    up, side = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    tail = p["tail"]
    parts: list[_Mf] = []

    def fin_root(chord: float, height: float) -> np.ndarray:
        x = _tail_root_x(p, chord, height)
        rad = float(_fuselage_radius(p, np.array([x]))[0])
        return np.array([x, _axis_y(p, x) + 0.4 * rad, 0.0])

    def stab_root(chord: float, half_span: float) -> tuple[float, float]:
        x = _tail_root_x(p, chord, 0.8 * half_span)
        return x, _axis_y(p, x)

    if tail in ("conventional", "t_tail"):
        root = fin_root(vc, vh)
        parts.append(_tail_surface(p, root, vc, up, vh, side))
        if tail == "conventional":
            parts += _stabiliser(p, *stab_root(hc, hs), hs, hc, dihedral_deg=4.0)
        else:  # stabiliser sits on the fin tip (tip chord _TIP * vc)
            sweep = math.tan(math.radians(p["tail_sweep_deg"]))
            tip_le = root[0] + 0.5 * vc - vh * sweep
            c = min(hc, 0.95 * _TIP * vc / 0.8)
            x0 = tip_le - 0.5 * c
            y0 = root[1] + vh - 0.3 * _REL_T * _TIP * vc
            parts += _stabiliser(p, x0, y0, 0.85 * hs, c, dihedral_deg=-2.0)
    elif tail == "twin_fin":
        x0, y0 = stab_root(hc, hs)
        parts += _stabiliser(p, x0, y0, hs, hc)
        sweep = math.tan(math.radians(p["tail_sweep_deg"]))
        f = 0.85  # spanwise station of the fins
        chord = hc * (1.0 - f * (1.0 - _TIP))
        le = x0 + 0.5 * hc - f * hs * sweep
        y_in = 0.3 * _REL_T * chord  # roots sit inside the stabiliser's thickness
        for sz in (-1.0, 1.0):
            root = np.array([le - 0.5 * chord, y0, sz * f * hs])
            parts.append(_tail_surface(p, root - y_in * up, 0.95 * chord, up, 0.75 * vh, side))
            parts.append(_tail_surface(p, root + y_in * up, 0.8 * chord, -up, 0.25 * vh, side))
    else:  # v_tail
        a = math.radians(p["v_tail_angle_deg"])
        reach = math.hypot(hs, vh) * 0.85
        x0, y0 = stab_root(vc, reach)
        for sz in (-1.0, 1.0):
            d = np.array([0.0, math.sin(a), sz * math.cos(a)])
            td = np.array([0.0, math.cos(a), -sz * math.sin(a)])
            parts.append(_tail_surface(p, np.array([x0, y0, 0.0]) - 0.3 * r * d, vc, d, reach, td))
    return parts


def _airplane(p: dict[str, Any]) -> _Mf:
    wings, geo = _wings(p)
    parts = [_fuselage(p)] + wings + _engines(p, geo) + _tail(p)
    return _union(parts)


# --------------------------------------------------------------------------- #
# tables
# --------------------------------------------------------------------------- #
def _table_extent(p: dict[str, Any]) -> tuple[float, float]:
    """Half-sizes (x, z) of the top: its half width and depth, or the radius twice."""
    if p["top"] == "round":
        return p["top_radius"], p["top_radius"]
    return 0.5 * p["top_width"], 0.5 * p["top_depth"]


def _table_top(p: dict[str, Any]) -> _Mf:
    h, t = p["height"], p["top_thickness"]
    if p["top"] == "round":
        return _cyl_y(p["top_radius"], h - t, h)
    return _box((p["top_width"], t, p["top_depth"]), (0.0, h - 0.5 * t, 0.0))


def _table_legs(p: dict[str, Any]) -> list[_Mf]:
    """Four legs from the floor into the top, square or round, with an optional apron (rails
    under the top joining the legs)."""
    h, t, lt = p["height"], p["top_thickness"], p["leg_thickness"]
    hx, hz = _table_extent(p)
    top = h - 0.5 * t  # legs end half-way into the top
    if p["top"] == "round":  # legs on the diagonals, inside the disc
        r = (p["top_radius"] - p["leg_inset"] - 0.5 * lt) / math.sqrt(2.0)
        xs, zs = r, r
    else:
        xs, zs = hx - p["leg_inset"] - 0.5 * lt, hz - p["leg_inset"] - 0.5 * lt
    parts: list[_Mf] = []
    for sx in (-1.0, 1.0):
        for sz in (-1.0, 1.0):
            if p["round_legs"]:
                parts.append(_cyl_y(0.5 * lt, 0.0, top, sx * xs, sz * zs))
            else:
                parts.append(_box((lt, top, lt), (sx * xs, 0.5 * top, sz * zs)))
    if p["apron"]:
        ah, at = p["apron_height"], p["apron_thickness"]
        y = h - t - 0.5 * ah + 0.005  # touching the top's underside
        for sz in (-1.0, 1.0):
            parts.append(_box((2.0 * xs, ah, at), (0.0, y, sz * zs)))
        for sx in (-1.0, 1.0):
            parts.append(_box((at, ah, 2.0 * zs), (sx * xs, y, 0.0)))
    return parts


def _table_pedestal(p: dict[str, Any]) -> list[_Mf]:
    """A central column on a disc or a star of spokes, with a mount plate under the top."""
    h, t, cr = p["height"], p["top_thickness"], p["column_radius"]
    hx, hz = _table_extent(p)
    reach = 0.9 * min(hx, hz)  # the foot stays under the top
    top = h - 0.5 * t
    parts: list[_Mf] = []
    if p["foot"] == "disc":
        ft = p["disc_thickness"]
        parts.append(_cyl_y(min(p["disc_radius"], reach), 0.0, ft))
        parts.append(_cyl_y(cr, 0.5 * ft, top))
    else:
        sl, sh = min(p["spoke_length"], reach), 0.04
        parts.append(_cyl_y(1.5 * cr, 0.0, 1.4 * sh))
        parts.append(_cyl_y(cr, 0.5 * sh, top))
        for k in range(p["n_spokes"]):
            ang = 2.0 * math.pi * k / p["n_spokes"]
            spoke = _box((sl, sh, 0.05), (0.5 * sl, 0.5 * sh, 0.0))
            rot = np.array([[math.cos(ang), 0.0, math.sin(ang)], [0.0, 1.0, 0.0], [-math.sin(ang), 0.0, math.cos(ang)]])
            parts.append(_affine(spoke, rot, (0.0, 0.0, 0.0)))
    parts.append(_cyl_y(min(0.8 * min(hx, hz), 2.5 * cr), h - t - 0.02, top))  # mount plate
    return parts


def _table_trestle(p: dict[str, Any]) -> list[_Mf]:
    """Two end supports (an upright panel on a foot bar along z) joined by a stretcher along x."""
    h, t = p["height"], p["top_thickness"]
    hx, hz = _table_extent(p)
    top = h - 0.5 * t
    w = p["trestle_width"]
    x = max(hx - p["trestle_inset"] - 0.5 * w, 0.3 * hx)
    if p["top"] == "round":  # the ends sit inside the disc: shorten the feet to the chord there
        hz = math.sqrt(max(p["top_radius"] ** 2 - x**2, (0.3 * p["top_radius"]) ** 2))
    foot_half = p["foot_length_ratio"] * hz
    foot_h, panel_t = 0.05, 0.6 * w
    parts: list[_Mf] = []
    for sx in (-1.0, 1.0):
        parts.append(_box((w, foot_h, 2.0 * foot_half), (sx * x, 0.5 * foot_h, 0.0)))  # foot bar
        parts.append(_box((panel_t, top - 0.5 * foot_h, 2.0 * w), (sx * x, 0.5 * (top + 0.5 * foot_h), 0.0)))  # upright
        parts.append(_box((w, 0.04, 2.0 * 0.8 * foot_half), (sx * x, h - t - 0.02 + 0.005, 0.0)))  # cleat under the top
    sh = p["stretcher_height"]
    parts.append(_box((2.0 * x, 0.05, 0.04), (0.0, sh, 0.0)))  # stretcher
    return parts


def _table(p: dict[str, Any]) -> _Mf:
    parts = [_table_top(p)]
    if p["base"] == "four_legs":
        parts += _table_legs(p)
    elif p["base"] == "pedestal":
        parts += _table_pedestal(p)
    else:
        parts += _table_trestle(p)
    return _union(parts)


def _build(family: str, p: dict[str, Any]) -> _Mf:
    """The manifold of one shape (looked up by name at call time, so a test can patch a builder)."""
    if family == "chairs":
        return _chair(p)
    if family == "airplanes":
        return _airplane(p)
    return _table(p)


# --------------------------------------------------------------------------- #
# public
# --------------------------------------------------------------------------- #
def _to_trimesh(m: _Mf) -> trimesh.Trimesh:
    """Manifold -> trimesh, centred on its bbox centre, longest side scaled to 1."""
    mesh = m.to_mesh()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    f = np.asarray(mesh.tri_verts, dtype=np.int64)
    lo, hi = v.min(0), v.max(0)
    v = (v - 0.5 * (lo + hi)) / float((hi - lo).max())
    return trimesh.Trimesh(vertices=v, faces=f, process=False)


class ProceduralError(RuntimeError):
    """An embedded shape could not be generated: a bug in our generator (or an
    incompatible manifold3d), never a bad user mesh, so it stops the run."""

    def __init__(self, family: str, index: int, seed: int, cause: str):
        self.family, self.index, self.seed, self.cause = family, int(index), int(seed), cause
        super().__init__(
            f"procedural {family}[{index}] (seed {seed}) could not be generated: {cause} "
            f"(manifold3d {_manifold_version()}; this is a bug in spodify.data.procedural, please report it)"
        )

    def __reduce__(self):  # picklable across worker processes
        return (ProceduralError, (self.family, self.index, self.seed, self.cause))


def _manifold_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("manifold3d")
    except PackageNotFoundError:  # pragma: no cover - installed with spodify
        return "unknown"


def generate_shape(family: str, index: int, seed: int = 0) -> trimesh.Trimesh:
    """Watertight, outward-oriented mesh of shape ``index`` of ``family``.

    Frame: y up, centred on the bounding-box centre, longest side = 1.
    Raises ProceduralError (family, index, seed, cause) if the shape cannot be built.
    """
    p = shape_params(family, index, seed)  # a bad family or index is the caller's ValueError
    try:
        m = _build(family, p)
        status = m.status()
        if status != manifold3d.Error.NoError or m.is_empty():
            raise RuntimeError(f"manifold status {status}, empty={m.is_empty()}")
        return _to_trimesh(m)
    except Exception as exc:
        raise ProceduralError(family, index, seed, f"{type(exc).__name__}: {exc}") from exc
