import numpy as np
import pytest
import pywt

from spodify.encoder.limiter import apply_limiter, invert_limiter, surface_level
from spodify.encoder.wavelet import dwt_lowpass, idwt_lowpass, lowpass_shape


@pytest.mark.parametrize("R,c", [(256, 130), (64, 34), (32, 18)])
def test_lowpass_shape_coif1(R, c):
    assert lowpass_shape(R, "coif1") == (c, c, c)


@pytest.mark.parametrize("wavelet", ["coif1", "bior6.8", "haar"])
def test_dwt_lowpass_matches_pywavelets(wavelet):
    x = np.random.default_rng(0).normal(size=(24, 24, 24))
    ours = dwt_lowpass(x, wavelet)
    ref = pywt.dwtn(x, wavelet, mode="symmetric")["aaa"]
    assert ours.shape == ref.shape
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("mode", ["symmetric", "reflect", "zero", "constant", "periodization"])
@pytest.mark.parametrize("wavelet", ["coif1", "db3", "haar"])
def test_lowpass_axis_matches_pywavelets_for_every_mode_and_odd_sizes(mode, wavelet):
    from spodify.encoder.wavelet import lowpass_axis

    x = np.random.default_rng(1).normal(size=(13, 8, 21))
    for axis in range(3):
        ref = pywt.dwt(x, wavelet, mode=mode, axis=axis)[0]
        ours = lowpass_axis(x, wavelet, axis, mode)
        assert ours.shape == ref.shape
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)
    f32 = dwt_lowpass(x.astype(np.float32), wavelet, mode)
    assert f32.dtype == np.float32
    np.testing.assert_allclose(f32, pywt.dwtn(x, wavelet, mode=mode)["aaa"], rtol=0, atol=1e-5)


def test_idwt_lowpass_matches_pywavelets_with_zero_details():
    x = np.random.default_rng(1).normal(size=(32, 32, 32))
    full = pywt.dwtn(x, "coif1", mode="symmetric")
    zeros = {k: (v if k == "aaa" else np.zeros_like(v)) for k, v in full.items()}
    ref = pywt.idwtn(zeros, "coif1", mode="symmetric")
    ours = idwt_lowpass(full["aaa"], 32, "coif1")
    assert ours.shape == (32, 32, 32)
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_full_dwt_idwt_round_trip_is_identity():
    """All eight blocks reconstruct exactly: the low-pass path differs only by the dropped details."""
    x = np.random.default_rng(2).normal(size=(20, 20, 20))
    rec = pywt.idwtn(pywt.dwtn(x, "coif1", mode="symmetric"), "coif1", mode="symmetric")
    np.testing.assert_allclose(rec, x, atol=1e-10)


def test_lowpass_reconstruction_of_smooth_field_is_accurate():
    """The SDF of a sphere survives low-pass-only reconstruction to a small fraction of a voxel
    wherever it is smooth (away from the kink at the centre and the box border)."""
    R = 64
    g = (np.arange(R) + 0.5) / R - 0.5
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    f = np.sqrt(X**2 + Y**2 + Z**2) - 0.3
    rec = idwt_lowpass(dwt_lowpass(f, "coif1"), R, "coif1")
    shell = np.abs(f) < 0.1
    assert np.abs(rec - f)[shell].max() < 0.1 / R  # measured 0.065 / R: the low-pass floor


def test_limiter_levels_and_inverse():
    f = np.linspace(-0.4, 0.4, 101)
    g = apply_limiter(f, "tanh", tanh_scale=1.0)
    assert np.all(np.diff(g) > 0) and g.max() < 0 and g.min() > -1
    assert surface_level("tanh") == pytest.approx(apply_limiter(np.array([0.0]), "tanh")[0])
    np.testing.assert_allclose(invert_limiter(g, "tanh"), f, atol=1e-6)
    assert apply_limiter(f, "clip", clip_value=0.1).max() == pytest.approx(0.1)
    assert surface_level("clip") == 0.0 and surface_level("none") == 0.0
    with pytest.raises(ValueError, match="unknown limiter"):
        apply_limiter(f, "sigmoid")


@pytest.mark.parametrize("wavelet,R", [("coif1", 64), ("coif1", 33), ("bior6.8", 32), ("haar", 16)])
def test_torch_inverse_matches_pywavelets(wavelet, R):
    import torch

    from spodify.encoder.wavelet import idwt_lowpass_torch

    rng = np.random.default_rng(3)
    c = lowpass_shape(R, wavelet)
    batch = rng.normal(size=(3, *c))
    ours = idwt_lowpass_torch(torch.from_numpy(batch), R, wavelet).numpy()
    for b in range(3):
        np.testing.assert_allclose(ours[b], idwt_lowpass(batch[b], R, wavelet), atol=1e-10)
    f32 = idwt_lowpass_torch(torch.from_numpy(batch).float(), R, wavelet).numpy()
    assert np.abs(f32 - ours).max() < 1e-5


# every PyWavelets mode: the inverse with zero details extends nothing (all modes but periodization agree)
@pytest.mark.parametrize("mode", pywt.Modes.modes)
@pytest.mark.parametrize("R", [16, 32, 64, 17])
def test_lowpass_idwt_equals_pywavelets_idwtn_with_zero_details(mode, R):
    """`LowpassIDWT` (banded, blocked GEMMs) = PyWavelets idwtn of 'aaa' with the seven detail
    blocks zero, cut to R³: float64 to 1e-12, float32 to round-off, batch > 1, buffers reused."""
    import torch

    from spodify.encoder.wavelet import LowpassIDWT

    rng = np.random.default_rng(R)
    x = rng.normal(size=(R, R, R))
    full = pywt.dwtn(x, "coif1", mode=mode)
    c = full["aaa"].shape
    assert c == lowpass_shape(R, "coif1", mode)
    batch = np.stack([full["aaa"], rng.normal(size=c), rng.normal(size=c)])
    refs = []
    for a in batch:
        zeros = {k: (a if k == "aaa" else np.zeros_like(v)) for k, v in full.items()}
        refs.append(pywt.idwtn(zeros, "coif1", mode=mode)[:R, :R, :R])
    refs = np.stack(refs)
    idwt = LowpassIDWT(R, "coif1", mode, block=8, reuse=True)
    np.testing.assert_allclose(idwt(torch.from_numpy(batch)).numpy(), refs, rtol=0, atol=1e-12)
    out = torch.empty((3, R, R, R))
    for _ in range(2):  # the second call reuses the intermediate buffers and `out`
        f32 = idwt(torch.from_numpy(batch).float(), out=out)
    assert f32 is out and f32.dtype == torch.float32
    assert np.abs(f32.numpy() - refs).max() < 2e-6 * np.abs(refs).max()


@pytest.mark.parametrize("block", [1, 4, 16, 1000])
def test_lowpass_idwt_block_size_changes_nothing(block):
    import torch

    from spodify.encoder.wavelet import LowpassIDWT

    c = lowpass_shape(32)
    a = torch.from_numpy(np.random.default_rng(5).normal(size=(2, *c)))
    ref = np.stack([idwt_lowpass(x, 32) for x in a.numpy()])
    np.testing.assert_allclose(LowpassIDWT(32, block=block)(a).numpy(), ref, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="low-pass blocks"):
        LowpassIDWT(32)(a[0])


@pytest.mark.parametrize("mode", ["symmetric", "reflect", "zero", "constant"])
@pytest.mark.parametrize("wavelet", ["coif1", "db3", "haar"])
def test_compiled_dwt_lowpass_matches_pywavelets_for_odd_sizes(mode, wavelet):
    """The compiled path of `dwt_lowpass` (float32/float64 grids in these modes) equals PyWavelets
    to float64 round-off, and float32 grids to float32 round-off (float64 accumulation)."""
    x = np.random.default_rng(2).normal(size=(13, 8, 21))
    ref = pywt.dwtn(x, wavelet, mode=mode)["aaa"]
    np.testing.assert_allclose(dwt_lowpass(x, wavelet, mode), ref, rtol=0, atol=1e-12)
    f32 = dwt_lowpass(x.astype(np.float32), wavelet, mode)
    assert f32.dtype == np.float32
    np.testing.assert_allclose(
        f32, pywt.dwtn(x.astype(np.float32).astype(np.float64), wavelet, mode=mode)["aaa"], rtol=0, atol=2e-6
    )
