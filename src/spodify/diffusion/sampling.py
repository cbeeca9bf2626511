"""Sampling the probability-flow ODE, with k-diffusion's shape of API.

A noise schedule is a function returning σ_0 > σ_1 > … > σ_N = 0, a solver takes
`(model, x, sigmas, callback=None, disable=True, …)` with x already at noise σ_0,
so a new schedule or a new solver is one function:

    s = sigmas(64)                                          Karras et al. (2022) eq. 5
    x = sample_heun(model, torch.randn(B, d) * s[0], s)     EDM Algorithm 2

The ODE is dx/dσ = (x − D(x; σ)) / σ. Heun's method costs two denoiser evaluations per
step except the last one, to σ = 0, which is Euler: N steps, 2N − 1 evaluations.
Optional churn S_churn adds noise back as in Algorithm 2. Time steps and the state
are float64; the state is cast to the model's dtype only for the denoiser call
(`float64_denoiser`, shared by sampling and inversion).

`sample` and `invert` are the convenience forms the rest of spodify calls (latents of
unit variance in, clean α̂ out, and back); their defaults are `SamplerConfig`'s.

Autoguidance (Karras et al. 2024, "Guiding a diffusion model with a bad version of itself")
is a denoiser, not a solver: `autoguided(model, guide, w)` returns
D_w(x; σ) = D_guide(x; σ) + w (D_model(x; σ) − D_guide(x; σ)), which any solver samples.
w = 1 is the model alone; w > 1 pushes each step away from where the weaker guide
puts its mass, towards the regions the model is sure of.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from spodify.config import SamplerConfig

Denoiser = Callable[[Tensor, Tensor], Tensor]  # D(x: (B, d), σ: (B,)) -> (B, d)
_S = SamplerConfig()  # the defaults, defined once in spodify.config


def sigmas(
    num_steps: int = _S.num_steps,
    sigma_min: float = _S.sigma_min,
    sigma_max: float = _S.sigma_max,
    rho: float = _S.rho,
    device: torch.device | str | None = None,
) -> Tensor:
    """Karras et al. (2022) eq. 5 noise levels, σ_0 = σ_max > … > σ_{N−1} = σ_min, then σ_N = 0.

    σ_i = (σ_max^{1/ρ} + i/(N−1) (σ_min^{1/ρ} − σ_max^{1/ρ}))^ρ. Returns (num_steps + 1,) float64.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    i = torch.arange(num_steps, dtype=torch.float64, device=device)
    ramp = i / max(num_steps - 1, 1)
    max_inv_rho, min_inv_rho = sigma_max ** (1 / rho), sigma_min ** (1 / rho)
    t_steps = (max_inv_rho + ramp * (min_inv_rho - max_inv_rho)) ** rho
    return torch.cat([t_steps, torch.zeros(1, dtype=torch.float64, device=device)])


get_sigmas_karras = sigmas  # k-diffusion's name for the same schedule


def _model_dtype(denoiser: Denoiser) -> Optional[torch.dtype]:
    """Dtype of the denoiser's parameters (None for a plain function: keep float64)."""
    if isinstance(denoiser, nn.Module):
        for p in denoiser.parameters():
            return p.dtype
    return None


def float64_denoiser(model: Denoiser) -> Callable[[Tensor, Tensor], Tensor]:
    """D(x, σ) on a float64 state: x (B, d) float64 and a scalar σ → D(x; σ) float64 (B, d).

    The model sees x and σ (expanded to (B,)) in its own parameters' dtype.
    """
    dtype = _model_dtype(model) or torch.float64

    def D(x: Tensor, sigma: Tensor) -> Tensor:
        return model(x.to(dtype), sigma.expand(x.shape[0]).to(dtype)).to(torch.float64)

    return D


def check_guidance_interval(sigma_lo: float, sigma_hi: float) -> tuple[float, float]:
    """(lo, hi) as floats, or ValueError unless 0 <= lo <= hi (hi may be inf)."""
    lo, hi = float(sigma_lo), float(sigma_hi)
    if not 0.0 <= lo <= hi:
        raise ValueError(f"guidance interval must satisfy 0 <= sigma_lo <= sigma_hi, got [{lo}, {hi}]")
    return lo, hi


def autoguided(model: Denoiser, guide: Denoiser, weight: float, sigma_lo: float = 0.0,
               sigma_hi: float = math.inf) -> Callable[[Tensor, Tensor], Tensor]:
    """D_w = D_guide + w (D_model − D_guide) for σ in [sigma_lo, sigma_hi], D_model elsewhere:
    (B, d) float64 x, σ → (B, d) float64.

    model, guide: denoisers D(x: (B, d), σ: (B,)) on the same normalised α̂ (each is called in
    its own parameters' dtype). weight = 1 returns the model's output exactly. The interval
    (Kynkäänniemi et al. 2024, "Applying guidance in a limited interval") decides by the
    batch's largest σ, so a solver's per-step σ (one value for the batch) is either guided or not.
    """
    if not math.isfinite(weight):
        raise ValueError(f"guidance weight must be finite, got {weight}")
    sigma_lo, sigma_hi = check_guidance_interval(sigma_lo, sigma_hi)
    D_model, D_guide = float64_denoiser(model), float64_denoiser(guide)
    everywhere = sigma_lo == 0.0 and sigma_hi == math.inf

    def D(x: Tensor, sigma: Tensor) -> Tensor:
        m = D_model(x, sigma)
        if weight == 1.0 or not (everywhere or sigma_lo <= float(sigma.max()) <= sigma_hi):
            return m
        g = D_guide(x, sigma)
        return g + weight * (m - g)

    return D


@torch.no_grad()
def sample_heun(
    model: Denoiser,
    x: Tensor,
    sigmas: Tensor,
    callback: Optional[Callable[[dict], None]] = None,
    disable: bool = True,
    S_churn: float = _S.S_churn,
    S_min: float = _S.S_min,
    S_max: float = _S.S_max,
    S_noise: float = _S.S_noise,
    generator: Optional[torch.Generator] = None,
) -> Tensor:
    """EDM Algorithm 2: Heun's 2nd-order method from σ_0 down the schedule `sigmas`.

    model(x: (B, d), σ: (B,)) → D(x; σ): (B, d). x: (B, d) at noise level sigmas[0]
    (latents × σ_0). A step to σ = 0 is Euler. With S_churn = 0 it is deterministic (pure
    ODE); the churn knobs are spelt as in the paper and SamplerConfig (k-diffusion's s_churn, s_tmin, …).
    `callback` gets {"i", "x", "sigma", "sigma_hat", "denoised"} after each step.
    Returns x at sigmas[-1], float64 (B, d).
    """
    D = float64_denoiser(model)
    sigmas = sigmas.to(torch.float64)
    num_steps = len(sigmas) - 1
    t_host = sigmas.tolist()  # for the churn test and the last step, without a device sync per step
    x_next = x.to(torch.float64)
    for i in tqdm(range(num_steps), desc="EDM sampling", unit="step", disable=disable, leave=False):
        t_cur, t_next = sigmas[i], sigmas[i + 1]
        x_cur = x_next

        # Increase noise temporarily (churn).
        gamma = min(S_churn / num_steps, math.sqrt(2) - 1) if S_churn > 0 and S_min <= t_host[i] <= S_max else 0.0
        t_hat = t_cur + gamma * t_cur
        if gamma > 0:
            eps = torch.randn(x_cur.shape, dtype=torch.float64, device=x_cur.device, generator=generator)
            x_hat = x_cur + (t_hat**2 - t_cur**2).sqrt() * S_noise * eps
        else:
            x_hat = x_cur

        # Euler step.
        denoised = D(x_hat, t_hat)
        d_cur = (x_hat - denoised) / t_hat
        x_next = x_hat + (t_next - t_hat) * d_cur

        # 2nd-order correction (Heun), except on the step to σ = 0.
        if t_host[i + 1] != 0:
            denoised = D(x_next, t_next)
            d_prime = (x_next - denoised) / t_next
            x_next = x_hat + (t_next - t_hat) * (0.5 * d_cur + 0.5 * d_prime)

        if callback is not None:
            callback({"i": i, "x": x_next, "sigma": t_cur, "sigma_hat": t_hat, "denoised": denoised})
    return x_next


@torch.no_grad()
def invert_heun(model: Denoiser, x: Tensor, sigmas: Tensor, disable: bool = True) -> Tensor:
    """The probability-flow ODE run upwards with Heun's method, over ascending σ > 0.

    x: (B, d) at sigmas[0]; returns x at sigmas[-1], float64 (B, d).
    """
    D = float64_denoiser(model)
    sigmas = sigmas.to(torch.float64)
    x_next = x.to(torch.float64)
    for i in tqdm(range(len(sigmas) - 1), desc="EDM inversion", unit="step", disable=disable, leave=False):
        t_cur, t_next = sigmas[i], sigmas[i + 1]
        x_cur = x_next
        d_cur = (x_cur - D(x_cur, t_cur)) / t_cur
        x_next = x_cur + (t_next - t_cur) * d_cur
        d_prime = (x_next - D(x_next, t_next)) / t_next
        x_next = x_cur + (t_next - t_cur) * (0.5 * d_cur + 0.5 * d_prime)
    return x_next


def sample(
    denoiser: Denoiser,
    latents: Tensor,
    num_steps: int = _S.num_steps,
    sigma_min: float = _S.sigma_min,
    sigma_max: float = _S.sigma_max,
    rho: float = _S.rho,
    S_churn: float = _S.S_churn,
    S_min: float = _S.S_min,
    S_max: float = _S.S_max,
    S_noise: float = _S.S_noise,
    callback: Optional[Callable[[dict], None]] = None,
    generator: Optional[torch.Generator] = None,
    progress: bool = False,
) -> Tensor:
    """Latents (B, d) standard normal → x at σ = 0, float64 (B, d): `sample_heun` over `sigmas(...)`.

    Keyword names follow the sampler config (`sampler.num_steps`, `sampler.S_churn`, …).
    """
    t_steps = sigmas(num_steps, sigma_min, sigma_max, rho, device=latents.device)
    return sample_heun(denoiser, latents.to(torch.float64) * t_steps[0], t_steps, callback=callback, disable=not progress,
                       S_churn=S_churn, S_min=S_min, S_max=S_max, S_noise=S_noise, generator=generator)


def invert(
    denoiser: Denoiser,
    x0: Tensor,
    num_steps: int = _S.num_steps,
    sigma_min: float = _S.sigma_min,
    sigma_max: float = _S.sigma_max,
    rho: float = _S.rho,
    progress: bool = False,
) -> Tensor:
    """Clean data x0 (B, d) (taken as x(σ_min), an error of order σ_min) → latents x(σ_max) / σ_max.

    `sample` with the same settings maps them back to (approximately) x0. Used for
    interpolation in latent space.
    """
    t_steps = sigmas(num_steps, sigma_min, sigma_max, rho, device=x0.device)[:-1].flip(0)
    return invert_heun(denoiser, x0, t_steps, disable=not progress) / t_steps[-1]


__all__ = ["Denoiser", "autoguided", "check_guidance_interval", "sigmas", "get_sigmas_karras", "float64_denoiser", "sample_heun", "invert_heun", "sample", "invert"]
