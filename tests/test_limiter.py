"""The limiter g (paper eq. 2): known values for every kind and scale, its inverse, its surface level."""

from __future__ import annotations

import numpy as np
import pytest

from spodify.encoder.limiter import LIMITERS, apply_limiter, invert_limiter, surface_level

F = np.array([-0.4, -0.1, -0.01, 0.0, 0.02, 0.1, 0.3], dtype=np.float32)


@pytest.mark.parametrize("k", [1.0, 3.0, 12.5])
def test_tanh_known_values_and_scale(k):
    g = apply_limiter(F, "tanh", tanh_scale=k)
    np.testing.assert_allclose(g, 0.5 * np.tanh(k * F.astype(np.float64)) - 0.5, rtol=1e-6, atol=1e-7)
    assert g.dtype == F.dtype
    # by hand at f = 0.1: ½ tanh(0.1 k) − ½
    assert float(g[5]) == pytest.approx(0.5 * np.tanh(0.1 * k) - 0.5, rel=1e-6)


def test_tanh_scale_changes_the_field():
    g1, g3 = apply_limiter(F, "tanh", 1.0), apply_limiter(F, "tanh", 3.0)
    assert float(g3[5]) == pytest.approx(-0.3543437, abs=1e-6)  # ½ tanh(0.3) − ½
    assert float(g1[5]) == pytest.approx(-0.4501660, abs=1e-6)  # ½ tanh(0.1) − ½
    assert np.all(np.abs(g3 - g1)[F != 0] > 1e-3)


@pytest.mark.parametrize("k", [1.0, 4.0])
def test_tanh_inverse_round_trip(k):
    np.testing.assert_allclose(invert_limiter(apply_limiter(F.astype(np.float64), "tanh", k), "tanh", k), F, atol=1e-6)


def test_clip_and_none():
    np.testing.assert_array_equal(apply_limiter(F, "clip", clip_value=0.1), np.clip(F, -0.1, 0.1))
    np.testing.assert_allclose(apply_limiter(F, "clip", clip_value=0.05), [-0.05, -0.05, -0.01, 0.0, 0.02, 0.05, 0.05], rtol=1e-6)
    np.testing.assert_array_equal(apply_limiter(F, "none"), F)
    np.testing.assert_array_equal(invert_limiter(F, "none"), F)
    with pytest.raises(ValueError, match="not invertible"):
        invert_limiter(F, "clip")


def test_surface_level_is_g_of_zero():
    for kind in LIMITERS:
        assert surface_level(kind) == pytest.approx(float(apply_limiter(np.zeros(1, np.float32), kind)[0]))
    assert surface_level("tanh") == -0.5


def test_unknown_limiter_names_the_choices():
    with pytest.raises(ValueError, match="unknown limiter 'tanhh'; choose one of tanh, clip, none"):
        apply_limiter(F, "tanhh")


@pytest.mark.parametrize("kind,k", [("tanh", 1.0), ("tanh", 3.0), ("tanh", 12.5), ("clip", 1.0), ("none", 1.0)])
def test_compiled_sign_and_limiter_equal_the_numpy_limiter(kind, k):
    """`field_kernels.signed_limited` (encode_mesh's one pass: sign + g, in place) against
    apply_limiter of the signed field: the tanh to 3e-7 (its rational form, float32), the others exactly."""
    from spodify.encoder.encode import _KIND
    from spodify.encoder.field_kernels import signed_limited

    rng = np.random.default_rng(0)
    dist = rng.uniform(0.0, 0.9, 100_003).astype(np.float32)
    dist[:7] = [0.0, 1e-6, 3e-4, 5e-4, 2.0, 7.0, 9.0]
    inside = rng.random(dist.shape) < 0.3
    ref = apply_limiter(np.where(inside, -dist, dist).astype(np.float32), kind, tanh_scale=k, clip_value=0.1)
    out = dist.copy()
    signed_limited(out, inside, _KIND[kind], k, 0.1, out)
    assert out.dtype == np.float32
    if kind == "tanh":
        np.testing.assert_allclose(out, ref, rtol=0, atol=3e-7)
        assert (out[~inside] >= -0.5).all() and (out[inside] <= -0.5).all()  # the side of the surface level
    else:
        np.testing.assert_array_equal(out, ref)
