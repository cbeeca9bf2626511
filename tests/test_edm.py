"""EDM preconditioning, training weight, Karras steps, and the Heun sampler on an exact Gaussian."""

from __future__ import annotations

import math

import pytest
import torch

from spodify.diffusion.edm import EDMPrecond, c_in, c_noise, c_out, c_skip, loss_weight, sample_training_sigma
from spodify.diffusion.sampling import get_sigmas_karras, invert, invert_heun, sample, sample_heun, sigmas

torch.set_num_threads(1)


def test_preconditioning_against_hand_values():
    # σ = 0.5, σ_d = 0.5: σ² + σ_d² = 0.5 → c_skip = 0.5, c_out = 0.25/√0.5, c_in = 1/√0.5
    s, sd = torch.tensor(0.5, dtype=torch.float64), 0.5
    assert c_skip(s, sd).item() == pytest.approx(0.5)
    assert c_out(s, sd).item() == pytest.approx(0.25 / math.sqrt(0.5))
    assert c_in(s, sd).item() == pytest.approx(1 / math.sqrt(0.5))
    assert c_noise(s).item() == pytest.approx(math.log(0.5) / 4)
    assert loss_weight(s, sd).item() == pytest.approx(0.5 / 0.0625)  # = 8
    # σ = 2, σ_d = 1: 5 → c_skip 1/5, c_out 2/√5, c_in 1/√5, λ = 5/4
    s = torch.tensor(2.0, dtype=torch.float64)
    assert (c_skip(s, 1.0).item(), c_out(s, 1.0).item(), c_in(s, 1.0).item()) == pytest.approx(
        (0.2, 2 / math.sqrt(5), 1 / math.sqrt(5))
    )
    assert loss_weight(s, 1.0).item() == pytest.approx(1.25)


def test_loss_weight_makes_target_unit_variance():
    # λ(σ) c_out(σ)² = 1: the weighted loss is F's plain MSE against its effective target.
    sigma = torch.logspace(-3, 2, 11, dtype=torch.float64)
    torch.testing.assert_close(loss_weight(sigma, 0.7) * c_out(sigma, 0.7) ** 2, torch.ones_like(sigma))
    # EDM's derivation: the effective target (y − c_skip (y + n)) / c_out has unit variance when Var y = σ_d².
    sk, co = c_skip(sigma, 0.7), c_out(sigma, 0.7)
    torch.testing.assert_close(((1 - sk) ** 2 * 0.49 + sk**2 * sigma**2) / co**2, torch.ones_like(sigma))


class _Const(torch.nn.Module):
    """F(x, c) = a constant vector: D(x; σ) = c_skip x + c_out a."""

    def __init__(self, d: int) -> None:
        super().__init__()
        self.a = torch.nn.Parameter(torch.linspace(-1, 1, d))

    def forward(self, x, c):
        return self.a.expand_as(x)


def test_precond_limits():
    d, sd = 8, 0.5
    D = EDMPrecond(_Const(d), sigma_data=sd)
    x = torch.randn(4, d)
    # σ → 0: D is the identity.
    torch.testing.assert_close(D(x, torch.full((4,), 1e-6)), x, atol=1e-5, rtol=0)
    # σ → ∞: c_skip → 0, c_out → σ_d, so D ≈ σ_d · F (the network's guess of the mean).
    big = D(x, torch.full((4,), 1e6))
    torch.testing.assert_close(big, sd * D.model.a.detach().expand_as(x), atol=1e-4, rtol=0)
    # Scalar σ broadcasts; the output keeps x's dtype.
    assert D(x.double(), 0.3).dtype == torch.float64


def test_precond_passes_c_in_x_and_c_noise():
    seen = {}

    class Spy(torch.nn.Module):
        def forward(self, x, c):
            seen["x"], seen["c"] = x, c
            return torch.zeros_like(x)

    D = EDMPrecond(Spy(), sigma_data=2.0)
    x, sigma = torch.randn(3, 5), torch.tensor([0.1, 1.0, 10.0])
    out = D(x, sigma)
    torch.testing.assert_close(seen["x"], x / (sigma[:, None] ** 2 + 4).sqrt())
    torch.testing.assert_close(seen["c"], sigma.log() / 4)
    torch.testing.assert_close(out, x * 4 / (sigma[:, None] ** 2 + 4))


def test_training_sigma_distribution():
    g = torch.Generator().manual_seed(0)
    ln_sigma = sample_training_sigma(200_000, -1.2, 1.2, generator=g).log()
    assert ln_sigma.shape == (200_000, 1)
    assert ln_sigma.mean().item() == pytest.approx(-1.2, abs=0.01)
    assert ln_sigma.std().item() == pytest.approx(1.2, abs=0.01)


def test_karras_steps():
    t = get_sigmas_karras(64, 0.002, 80.0, 5.0)
    assert t.shape == (65,) and t.dtype == torch.float64
    assert t[0].item() == pytest.approx(80.0) and t[-2].item() == pytest.approx(0.002) and t[-1].item() == 0.0
    assert torch.all(t[1:] < t[:-1])
    # The ρ-th root of the steps is uniformly spaced.
    torch.testing.assert_close(torch.diff(t[:-1] ** (1 / 5)), torch.full((63,), (0.002**0.2 - 80**0.2) / 63, dtype=torch.float64))
    assert get_sigmas_karras(1, 0.002, 80.0).tolist() == pytest.approx([80.0, 0.0])


def _gaussian(d: int = 512, seed: int = 0):
    """N(μ, Σ), Σ = Q diag(λ) Qᵀ with λ spanning four decades; its exact denoiser and PF-ODE endpoint."""
    g = torch.Generator().manual_seed(seed)
    Q, _ = torch.linalg.qr(torch.randn(d, d, generator=g, dtype=torch.float64))
    lam = torch.logspace(-4, 0, d, dtype=torch.float64)
    mu = torch.randn(d, generator=g, dtype=torch.float64)

    def denoiser(x, sigma):  # D(x; σ) = μ + Σ (Σ + σ² I)⁻¹ (x − μ)
        return mu + (((x - mu) @ Q) * lam / (lam + sigma.reshape(-1, 1) ** 2)) @ Q.T

    def endpoint(x_T, sigma_max):  # x(0) = μ + Σ^{½} (Σ + σ_max² I)^{-½} (x(σ_max) − μ)
        return mu + (((x_T - mu) @ Q) * (lam / (lam + sigma_max**2)).sqrt()) @ Q.T

    return denoiser, endpoint, g


def test_sampler_matches_exact_gaussian_flow():
    denoiser, endpoint, g = _gaussian()
    z = torch.randn(16, 512, generator=g, dtype=torch.float64)
    exact = endpoint(z * 80.0, 80.0)
    calls = []
    rmse = {}
    for n in (16, 32, 64):
        x = sample(denoiser, z, num_steps=n, rho=5.0, callback=lambda info: calls.append(info["i"]))
        assert x.dtype == torch.float64 and x.shape == z.shape
        rmse[n] = ((x - exact) ** 2).mean(dim=1).sqrt()
    # Independent implementation: ~1.3e-3 per sample at 64 steps, ρ = 5.
    assert rmse[64].max().item() < 2e-3
    # Second-order convergence: halving the step roughly quarters the error.
    assert (rmse[16] > 3 * rmse[32]).all() and (rmse[32] > 3 * rmse[64]).all()
    assert calls[-64:] == list(range(64))


def test_sampler_evaluation_count_and_dtype():
    n_calls, dtypes = [0], set()

    class Model(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(()))

        def forward(self, x, sigma):
            n_calls[0] += 1
            dtypes.add(x.dtype)
            return x * 0 + self.w

    x = sample(Model(), torch.randn(2, 4), num_steps=64)
    assert n_calls[0] == 127  # Heun everywhere except the last (Euler) step
    assert dtypes == {torch.float32} and x.dtype == torch.float64
    torch.testing.assert_close(x, torch.zeros_like(x))  # D ≡ 0 pulls every sample to 0


def test_churn_is_stochastic_and_seeded():
    denoiser, endpoint, g = _gaussian(d=16)
    z = torch.randn(4, 16, generator=g, dtype=torch.float64)
    kw = dict(num_steps=32, S_churn=10.0, S_min=0.05, S_max=50.0)
    a = sample(denoiser, z, generator=torch.Generator().manual_seed(1), **kw)
    b = sample(denoiser, z, generator=torch.Generator().manual_seed(1), **kw)
    c = sample(denoiser, z, generator=torch.Generator().manual_seed(2), **kw)
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)
    assert not torch.allclose(a, sample(denoiser, z, num_steps=32))


def test_inversion_round_trip():
    denoiser, endpoint, g = _gaussian(d=64)
    z = torch.randn(8, 64, generator=g, dtype=torch.float64)
    x0 = sample(denoiser, z, num_steps=128)
    z_back = invert(denoiser, x0, num_steps=128)
    assert ((z_back - z) ** 2).mean().sqrt().item() < 0.02


def test_k_diffusion_shaped_api_is_the_sampler():
    """sample() is sample_heun over sigmas(): latents × σ_0 in, the same float64 numbers out; invert likewise."""
    torch.manual_seed(0)

    class F(torch.nn.Module):  # a fixed nonlinear raw network
        def __init__(self) -> None:
            super().__init__()
            self.lin = torch.nn.Linear(3, 3)

        def forward(self, x, c):
            return torch.tanh(self.lin(x)) * (1 + c[:, None])

    net = EDMPrecond(F(), sigma_data=0.5)
    z = torch.randn(5, 3, dtype=torch.float64)
    s = sigmas(12, 0.002, 80.0, 5.0)
    assert torch.equal(s, get_sigmas_karras(12, 0.002, 80.0, 5.0)) and s[-1] == 0
    seen = []
    x = sample_heun(net, z * s[0], s, callback=lambda info: seen.append(info["i"]))
    assert torch.equal(x, sample(net, z, num_steps=12)) and seen == list(range(12))
    up = s[:-1].flip(0)
    assert torch.equal(invert_heun(net, x, up) / up[-1], invert(net, x, num_steps=12))


def test_sampler_defaults_are_the_sampler_config():
    """sigmas / sample / invert / sample_heun take their defaults from SamplerConfig (the one place;
    train.yaml and generate.yaml restate none of them)."""
    import inspect

    from spodify.config import SamplerConfig
    from spodify.diffusion import sampling

    cfg = vars(SamplerConfig())
    for fn in (sampling.sigmas, sampling.sample, sampling.invert, sampling.sample_heun):
        params = inspect.signature(fn).parameters
        named = {k: p.default for k, p in params.items() if k in cfg}  # one spelling: SamplerConfig's
        assert named and named == {k: cfg[k] for k in named}, fn.__name__


def test_autoguidance_matches_the_closed_form_for_two_gaussians():
    """Model N(0, a), guide N(0, b) per feature: D_w = c(σ) x with c = w a/(a+σ²) + (1−w) b/(b+σ²),
    so the PF-ODE ends at x(0) = x(σ_max) (a/(a+σ_max²))^{w/2} (b/(b+σ_max²))^{(1−w)/2}: a variance
    of a^w b^{1−w} — for w > 1 and a guide broader than the model, sharper than the model itself."""
    from spodify.diffusion.sampling import autoguided

    d = 32
    a = torch.logspace(-3, 0, d, dtype=torch.float64)  # the model's variances
    b = 2.0 * a  # a weaker guide: twice as broad
    model = lambda x, s: x * a / (a + s.reshape(-1, 1) ** 2)  # noqa: E731
    guide = lambda x, s: x * b / (b + s.reshape(-1, 1) ** 2)  # noqa: E731
    z = torch.randn(64, d, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    S = 80.0
    for w in (0.0, 1.0, 2.0, 3.0):
        exact = z * S * (a / (a + S**2)) ** (w / 2) * (b / (b + S**2)) ** ((1 - w) / 2)
        rel = {}
        for n in (32, 64, 128):
            x = sample(autoguided(model, guide, w), z, num_steps=n, sigma_max=S)
            rel[n] = ((x - exact).norm(dim=1) / exact.norm(dim=1)).max().item()
        assert rel[128] < 3e-3, (w, rel)  # measured 1.0e-3 (w = 0) to 2.1e-3 (w = 3)
        assert rel[32] > 3 * rel[64] > 9 * rel[128], (w, rel)  # Heun's second order, guided or not
    # w = 1 is the model alone, bit for bit; w = 0 the guide alone.
    torch.testing.assert_close(sample(autoguided(model, guide, 1.0), z, num_steps=16), sample(model, z, num_steps=16), rtol=0, atol=0)
    torch.testing.assert_close(sample(autoguided(model, guide, 0.0), z, num_steps=16), sample(guide, z, num_steps=16))
    # w = 2 halves the log-variance gap the other way: variance a²/b = a/2 (checked on the endpoint above; here its spread)
    x2 = sample(autoguided(model, guide, 2.0), z.repeat(64, 1), num_steps=64)
    ratio = (x2.var(0) / (a / 2)).mean().item()
    assert 0.8 < ratio < 1.2


def test_autoguidance_rejects_a_non_finite_weight():
    from spodify.diffusion.sampling import autoguided

    with pytest.raises(ValueError, match="finite"):
        autoguided(lambda x, s: x, lambda x, s: x, float("nan"))


def test_autoguidance_interval_guides_only_inside_it():
    """Inside [lo, hi] D_w = D_g + w (D_m − D_g); outside, D_m exactly; the guide is not called there."""
    from spodify.diffusion.sampling import autoguided

    calls = []
    model = lambda x, s: x * 0.5  # noqa: E731
    guide = lambda x, s: calls.append(float(s.max())) or x * 0.25  # noqa: E731
    D = autoguided(model, guide, 3.0, sigma_lo=0.1, sigma_hi=1.0)
    x = torch.ones(2, 3, dtype=torch.float64)
    for s, expected in ((0.05, 0.5), (0.1, 0.25 + 3 * 0.25), (0.5, 1.0), (1.0, 1.0), (2.0, 0.5)):
        torch.testing.assert_close(D(x, torch.tensor(s, dtype=torch.float64)), x * expected)
    assert calls == [0.1, 0.5, 1.0]
    # through the sampler: guidance only below σ = 1 changes the samples, and less than guidance everywhere
    a, b = torch.logspace(-3, 0, 8, dtype=torch.float64), None
    b = 2.0 * a
    m = lambda x, s: x * a / (a + s.reshape(-1, 1) ** 2)  # noqa: E731
    g = lambda x, s: x * b / (b + s.reshape(-1, 1) ** 2)  # noqa: E731
    z = torch.randn(16, 8, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    alone, low, full = (sample(f, z, num_steps=32) for f in (m, autoguided(m, g, 3.0, 0.0, 1.0), autoguided(m, g, 3.0)))
    assert 0 < (low - alone).norm() < (full - alone).norm()
    with pytest.raises(ValueError, match="interval"):
        autoguided(m, g, 2.0, sigma_lo=2.0, sigma_hi=1.0)
