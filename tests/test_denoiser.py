"""The MLP denoiser, the α normalisation and the loss (closed-form L_C = materialised L_C)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from spodify.diffusion.denoiser import MLPDenoiser, count_parameters
from spodify.diffusion.edm import EDMPrecond
from spodify.diffusion.loss import (
    SpoDifyLoss,
    check_basis_shortcut,
    loss_alpha,
    loss_basis_closed_form,
    loss_basis_materialized,
)
from spodify.diffusion.normalize import AlphaNormalizer
from spodify.testing import make_synthetic_artifact

torch.set_num_threads(1)


@pytest.mark.parametrize("embedding", ["fourier", "positional"])
def test_denoiser_shapes_and_zero_init(embedding):
    F = MLPDenoiser(d=24, width=32, depth=2, emb_dim=16, embedding=embedding)
    x, c = torch.randn(5, 24), torch.randn(5)
    out = F(x, c)
    assert out.shape == (5, 24)
    torch.testing.assert_close(out, torch.zeros_like(out))  # zero-initialised output: D = c_skip x at start
    # After one gradient step every parameter group is reachable (zero-init does not block learning).
    opt = torch.optim.SGD(F.parameters(), lr=0.1)
    for _ in range(3):
        opt.zero_grad()
        (F(x, c) - x).square().mean().backward()
        opt.step()
    assert F.blocks[0].fc2.weight.abs().sum() > 0 and F.modulation.weight.abs().sum() > 0


def test_denoiser_noise_conditioning_matters():
    torch.manual_seed(0)
    F = MLPDenoiser(d=8, width=16, depth=1, emb_dim=16)
    for p in F.parameters():  # leave zero-init: random weights so the output depends on c_noise
        torch.nn.init.normal_(p, std=0.3)
    x = torch.randn(1, 8).expand(2, 8)
    out = F(x, torch.tensor([-1.0, 1.0]))
    assert not torch.allclose(out[0], out[1])


def test_default_model_size():
    # model=mlp (ModelConfig's values): 4–8M parameters at d = 512.
    n = count_parameters(MLPDenoiser(d=512))
    assert 4e6 <= n <= 8e6, n


def test_normalizer_round_trip_and_range():
    rng = np.random.default_rng(0)
    alpha = rng.standard_normal((50, 6)) * [100, 10, 1, 0.1, 1e-3, 0]  # last column constant
    alpha[:, 5] = 7.0
    norm = AlphaNormalizer.fit(alpha)
    y = norm.normalize(alpha)
    assert y[:, :5].min(0) == pytest.approx(-3) and y[:, :5].max(0) == pytest.approx(3)
    np.testing.assert_allclose(y[:, 5], 0.0)  # zero range: normalised to 0, no division by zero
    np.testing.assert_allclose(norm.denormalize(y), alpha, rtol=1e-12, atol=1e-12)
    t = torch.as_tensor(alpha, dtype=torch.float64)
    torch.testing.assert_close(norm.denormalize(norm.normalize(t)), t)
    np.testing.assert_allclose(norm.scale, (norm.alpha_max - norm.alpha_min) / 6)


def test_closed_form_equals_materialised_on_synthetic_artifact(tmp_path):
    art = make_synthetic_artifact(tmp_path / "art", n_fit=48, n_heldout=4, coeff_shape=(10, 10, 10))
    for d in (8, 32, art.rank):
        closed, materialised = check_basis_shortcut(art.features[:, :d], art.basis(d), seed=d)
        assert closed > 0
        assert closed == pytest.approx(materialised, rel=1e-5)
    # float32, as in training (V float32 on the device): still equal to ~1e-5.
    closed, materialised = check_basis_shortcut(art.features[:, :16], art.basis(16), dtype=torch.float32, block_rows=333)
    assert closed == pytest.approx(materialised, rel=1e-4)


def test_loss_terms_and_lambda_mix(tmp_path):
    torch.manual_seed(0)
    art = make_synthetic_artifact(tmp_path / "art", n_fit=40, n_heldout=0, coeff_shape=(6, 6, 6))
    d = 12
    norm = AlphaNormalizer.fit(art.features[:, :d])
    y = torch.as_tensor(norm.normalize(art.features[:, :d]), dtype=torch.float32)
    V = torch.as_tensor(np.asarray(art.basis(d)))
    s, amin = torch.as_tensor(norm.scale, dtype=torch.float32), torch.as_tensor(norm.alpha_min, dtype=torch.float32)
    net = EDMPrecond(MLPDenoiser(d, width=16, depth=1, emb_dim=8), sigma_data=float(y.std()))
    terms = {}
    for mode in ("closed_form", "materialize"):
        loss = SpoDifyLoss(0.3, amin, s, basis_mode=mode)
        terms[mode] = loss(net, y, V=V, generator=torch.Generator().manual_seed(1))
    a, b = terms["closed_form"], terms["materialize"]
    assert a.loss.shape == a.sigma.shape == (40,)
    torch.testing.assert_close(a.sigma, b.sigma)
    torch.testing.assert_close(a.loss_basis, b.loss_basis, rtol=1e-4, atol=0)
    torch.testing.assert_close(a.loss, 0.7 * a.loss_alpha + 0.3 * a.loss_basis)
    with pytest.raises(ValueError, match="materialize"):
        SpoDifyLoss(0.3, amin, s, basis_mode="materialize")(net, y)
    with pytest.raises(ValueError, match="basis_mode"):
        SpoDifyLoss(0.3, amin, s, basis_mode="exact")


def test_loss_functions_by_hand():
    D = torch.tensor([[1.0, 2.0]])
    y = torch.tensor([[0.0, 0.0]])
    w = torch.tensor([[2.0]])
    s = torch.tensor([3.0, 0.5])
    assert loss_alpha(D, y, w).item() == pytest.approx(2 * (1 + 4) / 2)
    # ‖s ⊙ e‖² / ‖s‖² = (9·1 + 0.25·4) / (9 + 0.25)
    assert loss_basis_closed_form(D, y, w, s).item() == pytest.approx(2 * (9 + 1) / 9.25)
    V = torch.eye(4)[:, :2]  # orthonormal columns
    assert loss_basis_materialized(D, y, w, torch.tensor([5.0, -1.0]), s, V).item() == pytest.approx(2 * (9 + 1) / 9.25)


def test_basis_loss_equals_alpha_loss_for_an_even_error():
    """The convention that makes λ meaningful: for the same error in every feature L_C = L_α,
    whatever the scales s; for an error only in the low-energy features L_C ≪ L_α."""
    w = torch.tensor([[1.5]])
    s = torch.tensor([10.0, 1.0, 0.1, 0.01])
    y = torch.zeros(1, 4)
    even = torch.full((1, 4), 0.7)
    assert loss_basis_closed_form(even, y, w, s).item() == pytest.approx(loss_alpha(even, y, w).item(), rel=1e-6)
    tail = torch.tensor([[0.0, 0.0, 1.0, 1.0]])
    assert loss_basis_closed_form(tail, y, w, s).item() < 1e-3 * loss_alpha(tail, y, w).item()


@pytest.mark.parametrize("kind", ["minmax", "standard", "global"])
def test_normalizer_kinds_round_trip_and_their_statistics(kind):
    rng = np.random.default_rng(1)
    alpha = rng.standard_normal((400, 5)) * [50.0, 5.0, 1.0, 0.1, 0.01] + [200.0, 0.0, 1.0, 0.0, -1.0]
    norm = AlphaNormalizer.fit(alpha, kind=kind)
    y = norm.normalize(alpha)
    np.testing.assert_allclose(norm.denormalize(y), alpha, rtol=1e-12, atol=1e-10)
    if kind == "minmax":  # each dimension spans [-3, 3] exactly, and the map is the affine one through its min and max
        np.testing.assert_allclose(y.min(0), -3)
        np.testing.assert_allclose(y.max(0), 3)
        lo, hi = alpha.min(0), alpha.max(0)
        np.testing.assert_allclose(y, 6 * (alpha - lo) / (hi - lo) - 3, rtol=1e-12, atol=1e-12)
    elif kind == "standard":  # the z-score, computed here independently
        np.testing.assert_allclose(y.mean(0), 0, atol=1e-12)
        np.testing.assert_allclose(y.std(0), 1)
        np.testing.assert_allclose(y, (alpha - alpha.mean(0)) / alpha.std(0), rtol=1e-10, atol=1e-10)
    else:  # one scale: centred, mean per-dimension variance 1, the spectrum's ratios kept
        np.testing.assert_allclose(y.mean(0), 0, atol=1e-12)
        assert np.mean(y.var(0)) == pytest.approx(1.0)
        np.testing.assert_allclose(y.std(0) / y.std(0)[0], alpha.std(0) / alpha.std(0)[0])
        np.testing.assert_allclose(norm.scale, norm.scale[0])
    with pytest.raises(ValueError, match="alpha_normalization"):
        AlphaNormalizer.fit(alpha, kind="zscore")


def test_denoiser_defaults_are_the_model_config():
    """MLPDenoiser's signature takes its defaults from ModelConfig (model=mlp adds none of its own:
    tests/test_config.py::test_default_configs_restate_no_schema_value)."""
    import inspect

    from spodify.config import ModelConfig

    params = inspect.signature(MLPDenoiser).parameters
    for name, value in vars(ModelConfig()).items():
        if name != "_target_":
            assert params[name].default == value, name
    assert ModelConfig._target_ == f"{MLPDenoiser.__module__}.{MLPDenoiser.__name__}"
