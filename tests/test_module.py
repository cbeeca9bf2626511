"""SpoDifyModule's per-step mechanics: the EMA update and gradient clipping, called as Lightning calls them."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from spodify.config import TrainConfig
from spodify.training.module import SpoDifyModule


def _module(**over) -> SpoDifyModule:
    cfg = OmegaConf.structured(TrainConfig)
    cfg.d = 6
    cfg.model = OmegaConf.merge(cfg.model, {"width": 16, "depth": 2, "emb_dim": 8})
    for k, v in over.items():
        OmegaConf.update(cfg, k, v, merge=False)
    return SpoDifyModule.from_config(cfg)


def _fill(net: torch.nn.Module, value: float) -> None:
    with torch.no_grad():
        for p in net.parameters():
            p.fill_(value)


@pytest.mark.parametrize(
    "decay, every, warmup, expected",
    [
        (0.9, 1, False, 0.1),  # θ_ema ← 0.9·0 + 0.1·1
        (0.9, 2, False, 1 - 0.81),  # every 2 steps with decay² (t = 0 is an update step)
        (0.9, 1, True, 0.9),  # warm-up at t = 0: β = min(0.9, 1/10) = 0.1
        (0.5, 1, False, 0.5),
    ],
)
def test_ema_update_is_beta_old_plus_one_minus_beta_new(decay, every, warmup, expected):
    m = _module(**{"ema.gamma": None, "ema.decay": decay, "ema.update_every": every, "ema.warmup": warmup})
    _fill(m.net, 1.0)
    _fill(m.net_ema, 0.0)
    m._update_ema()
    for (name, p), q in zip(m.net_ema.named_parameters(), m.net.parameters()):
        torch.testing.assert_close(p, torch.full_like(p, expected), msg=name)
        assert torch.all(q == 1.0)  # the trained weights are not touched
    m._update_ema()  # a second update at the same t moves the EMA again toward θ
    first = next(m.net_ema.parameters()).flatten()[0].item()
    assert first == pytest.approx(1 - (1 - expected) ** 2, rel=1e-6)


@pytest.mark.parametrize("gamma, k", [(0.0, 1), (2.0, 1), (2.0, 3), (6.94, 2)])
def test_power_ema_is_the_iterates_weighted_by_step_to_the_gamma(gamma, k):
    """The recursion θ_ema ← β θ_ema + (1 − β) θ_t with ema_beta's power profile equals the closed
    form Σ_τ (τ^(γ+1) − (τ−k)^(γ+1)) / T^(γ+1) θ_τ over the update steps τ = k, 2k, …, T; at γ = 0,
    k = 1 that is the plain mean of all iterates."""
    from spodify.training.ema import ema_beta

    rng = np.random.default_rng(0)
    steps = np.arange(k, 301, k)
    theta = rng.normal(size=(steps.size, 5))
    ema = np.zeros(5)
    for t, th in zip(steps, theta):
        beta = ema_beta(int(t), k, gamma=gamma)
        ema = beta * ema + (1 - beta) * th
    T = steps[-1]
    w = (steps ** (gamma + 1) - (steps - k) ** (gamma + 1)) / T ** (gamma + 1)
    assert w.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(ema, w @ theta, rtol=1e-10, atol=1e-12)
    if gamma == 0 and k == 1:
        np.testing.assert_allclose(ema, theta.mean(0), rtol=1e-10)
    late = w[steps > T / 2].sum()  # the weight on the second half of the run: more with larger γ
    assert late == pytest.approx(1 - 0.5 ** (gamma + 1), abs=2 * k / T * (gamma + 1))


def test_exponential_ema_beta_keeps_the_decay_and_warm_up():
    from spodify.training.ema import ema_beta

    assert ema_beta(20_000, 1, decay=0.999, warmup=True, gamma=None) == pytest.approx(0.999)  # (1+t)/(10+t) > 0.999 from t = 8991
    assert ema_beta(5000, 1, decay=0.999, warmup=True, gamma=None) == pytest.approx(5001 / 5010)
    assert ema_beta(10, 1, decay=0.999, warmup=True, gamma=None) == pytest.approx(11 / 20)
    assert ema_beta(10, 2, decay=0.9, warmup=False, gamma=None) == pytest.approx(0.81)


def test_ema_is_the_sampling_network_and_starts_as_a_copy():
    m = _module()
    assert m.denoiser is m.net_ema
    for p, q in zip(m.net_ema.parameters(), m.net.parameters()):
        assert torch.equal(p, q) and not p.requires_grad
    plain = _module(**{"ema.enabled": False})
    assert plain.net_ema is None and plain.denoiser is plain.net
    plain._update_ema()  # no EMA: nothing to do, no error


def _with_grads(m: SpoDifyModule, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    for p in m.net.parameters():
        p.grad = torch.randn(p.shape, generator=g) * 3.0
    return [p.grad.clone() for p in m.net.parameters()]


@pytest.mark.parametrize("max_norm", [0.5, 1e6])
def test_gradient_clipping_scales_gradients_in_place(max_norm):
    """Unfused AdamW: configure_gradient_clipping divides every gradient by max(1, ‖g‖/max_norm)."""
    m = _module(**{"optim.grad_clip": max_norm})
    grads = _with_grads(m)
    norm = torch.linalg.vector_norm(torch.stack([g.norm() for g in grads]))
    assert norm > 1.0
    opt = torch.optim.AdamW(m.net.parameters(), lr=1e-3, fused=False)
    m.configure_gradient_clipping(opt)
    factor = min(1.0, max_norm / float(norm))
    for p, g in zip(m.net.parameters(), grads):
        torch.testing.assert_close(p.grad, g * factor)
    after = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in m.net.parameters()]))
    assert float(after) == pytest.approx(min(float(norm), max_norm), rel=1e-5)


def test_gradient_clipping_folded_into_fused_adamw_equals_clip_grad_norm():
    """Fused AdamW: the module's hook (grad_scale) gives the step of clip_grad_norm_ + AdamW.

    eps = 1 makes the step depend on the gradient's scale (Adam's first step is otherwise
    nearly sign(g)), so a clipping that does nothing gives a different step."""
    m = _module(**{"optim.grad_clip": 0.5})
    ref, raw = copy.deepcopy(m.net), copy.deepcopy(m.net)
    grads = _with_grads(m)
    for net in (ref, raw):
        for p, g in zip(net.parameters(), grads):
            p.grad = g.clone()
    norm = float(torch.linalg.vector_norm(torch.stack([g.norm() for g in grads])))
    opt = torch.optim.AdamW(m.net.parameters(), lr=1e-2, eps=1.0, fused=True)
    m.configure_gradient_clipping(opt)
    assert float(opt.grad_scale) == pytest.approx(norm / 0.5, rel=1e-5)  # rides on the fused kernel
    opt.step()
    torch.nn.utils.clip_grad_norm_(ref.parameters(), 0.5)
    torch.optim.AdamW(ref.parameters(), lr=1e-2, eps=1.0, fused=False).step()
    torch.optim.AdamW(raw.parameters(), lr=1e-2, eps=1.0, fused=False).step()
    for p, q, r in zip(m.net.parameters(), ref.parameters(), raw.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)
    assert not all(torch.allclose(q, r, rtol=1e-5, atol=1e-7) for q, r in zip(ref.parameters(), raw.parameters()))


def test_gradient_clip_val_overrides_and_zero_disables():
    m = _module(**{"optim.grad_clip": 0.0})
    grads = _with_grads(m)
    m.configure_gradient_clipping(torch.optim.AdamW(m.net.parameters(), fused=False))
    for p, g in zip(m.net.parameters(), grads):
        assert torch.equal(p.grad, g)  # grad_clip 0: no clipping
    m.configure_gradient_clipping(torch.optim.AdamW(m.net.parameters(), fused=False), gradient_clip_val=0.25)
    after = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in m.net.parameters()]))
    assert float(after) == pytest.approx(0.25, rel=1e-5)


# ----------------------------------------------------------------------------- built parts (_target_)
def test_the_module_receives_built_parts():
    """SpoDifyModule(cfg, net, optimizer): the network it is given, the optimizer partial it is given."""
    import functools

    from spodify.diffusion.denoiser import MLPDenoiser

    cfg = OmegaConf.structured(TrainConfig)
    cfg.d = 6
    net = MLPDenoiser(d=6, width=8, depth=1, emb_dim=8)
    m = SpoDifyModule(cfg, net, functools.partial(torch.optim.SGD, lr=0.25))
    assert m.net.model is net and m.net_ema.model is not net
    opt = m.configure_optimizers()
    assert type(opt) is torch.optim.SGD and opt.defaults["lr"] == 0.25  # no fused: SGD's partial did not ask for it
    assert [p for g in opt.param_groups for p in g["params"]] == list(m.net.parameters())


def _composed(*overrides: str):
    from hydra import compose, initialize_config_dir

    from spodify.entry import register_configs

    register_configs()
    conf = Path(__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base=None):
        return compose("train", overrides=["d=6", *overrides])


def test_parts_follow_the_command_line():
    """model=mlp_small, optim.lr=…, optim._target_=…, loss.lambda=… reach the objects the module is made of."""
    m = SpoDifyModule.from_config(_composed("model=mlp_small", "optim.lr=0.003", "loss.lambda=0.7"))
    assert (m.net.model.width, m.net.model.depth) == (128, 2) and m.lam == 0.7
    opt = m.configure_optimizers()
    assert type(opt) is torch.optim.AdamW and opt.defaults["lr"] == 0.003 and opt.defaults["fused"] is True
    assert opt.defaults["betas"] == (0.9, 0.999)
    adam = SpoDifyModule.from_config(_composed("optim._target_=torch.optim.Adam", "optim.fused=false")).configure_optimizers()
    assert type(adam) is torch.optim.Adam and not adam.defaults["fused"]


def test_hydra_and_the_checkpoint_loader_build_the_same_network():
    """Training builds F with hydra.utils.instantiate; Generator.from_checkpoint with build_network (torch only)."""
    from spodify.diffusion.generator import build_network
    from spodify.training.module import instantiate_parts

    cfg = _composed("model=mlp_small")
    torch.manual_seed(3)
    net = instantiate_parts(cfg).net
    torch.manual_seed(3)
    plain = build_network(OmegaConf.to_container(cfg.model), 6)
    assert type(net) is type(plain)
    a, b = net.state_dict(), plain.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


# ----------------------------------------------------------------------------- logged sums, by name
def test_training_sums_sit_in_their_named_slots():
    """TrainingSums.add puts L, L_α, L_C and the σ-binned sums where SumSlots says; the logged means follow."""
    from spodify.diffusion.loss import LossTerms

    m = _module(**{"monitor.sigma_bins": 3})
    slots = m.sums.slots
    assert (slots.bins, slots.size, slots.grad_norm, slots.guide_loss) == (3, 11, 9, 10)
    edges = m.sigma_edges.exp()
    sigma = torch.stack([edges[0] / 2, edges[1] * 2, edges[1] * 2])  # bin 0, then bin 2 twice (bin 1 empty)
    terms = LossTerms(sigma=sigma, loss_alpha=torch.tensor([1.0, 2.0, 3.0]), loss_basis=torch.tensor([0.5, 0.5, 1.0]),
                      loss=torch.tensor([1.0, 2.0, 4.0]))
    m.sums.add(terms, m.sigma_edges)
    m.sums.add_at(slots.grad_norm, torch.tensor(5.0))
    assert m.guide is not None  # the default trains a guide: its loss has a slot of its own
    m.sums.add_at(slots.guide_loss, torch.tensor(1.5))
    acc = m.sums.acc
    assert acc[slots.LOSS] == 7.0 and acc[slots.LOSS_ALPHA] == 6.0 and acc[slots.LOSS_BASIS] == 2.0
    assert acc[slots.loss_by_sigma].tolist() == [1.0, 0.0, 6.0] and acc[slots.count_by_sigma].tolist() == [1.0, 0.0, 2.0]
    metrics = m.sums.means(acc.tolist(), world=1, names=m.sigma_bin_names())
    low, _, high = m.sigma_bin_names()
    assert metrics == {"train/loss": pytest.approx(7 / 3), "train/loss_alpha": 2.0, "train/loss_basis": pytest.approx(2 / 3),
                       f"train_loss_by_sigma/{low}": 1.0, f"train_loss_by_sigma/{high}": 3.0, "train/grad_norm": 5.0,
                       "train/guide_loss": pytest.approx(0.5)}
    assert m.sums.means(acc.tolist(), world=2, names=m.sigma_bin_names())["train/loss"] == pytest.approx(7 / 6)  # sums over 2 ranks' samples


def test_validation_means_come_from_the_named_sums():
    from spodify.training.module import VAL_SUMS

    m = _module()
    logged = {}
    m.log_dict = lambda metrics, **kw: logged.update(metrics)  # type: ignore[method-assign]
    m._val_sums = torch.tensor([dict(loss=6.0, loss_alpha=4.0, loss_basis=2.0, count=3.0)[k] for k in VAL_SUMS], dtype=torch.float64)
    m.on_validation_epoch_end()
    assert logged == {"val/loss": 2.0, "val/loss_alpha": pytest.approx(4 / 3), "val/loss_basis": pytest.approx(2 / 3)}


class _FixedError(torch.nn.Module):
    """A 'denoiser' whose output is y + δ whatever the noise: the loss terms then follow from δ and σ alone."""

    def __init__(self, y: torch.Tensor, delta: torch.Tensor, sigma_data: float) -> None:
        super().__init__()
        self.y, self.delta = y, delta
        self.register_buffer("sigma_data", torch.tensor(sigma_data))

    def forward(self, x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        return self.y + self.delta


@pytest.mark.parametrize("basis_mode", ["closed_form", "materialize"])
def test_the_basis_loss_weights_the_error_by_the_span_of_each_dimension(basis_mode):
    """L_C = w ‖s ⊙ e‖² / ‖s‖² with s = (α_max − α_min)/6, the span, never α_min (module's loss, both modes):
    checked against the DWT-coefficient error computed here, (denorm(D) − denorm(y)) V_dᵀ."""
    from spodify.diffusion.edm import loss_weight
    from spodify.diffusion.normalize import AlphaNormalizer

    d = 6
    lo = np.array([5.0, -2.0, 0.3, 10.0, -7.0, 1.0])
    hi = lo + np.array([60.0, 6.0, 0.6, 0.06, 3.0, 12.0])  # spans far from the minima
    module = _module(**{"loss.lambda": 1.0, "loss.basis_mode": basis_mode})
    module.set_data_stats(AlphaNormalizer(lo, hi), 0.7, {})
    g = torch.Generator().manual_seed(0)
    V, _ = torch.linalg.qr(torch.randn(40, d, generator=g, dtype=torch.float64))
    if basis_mode == "materialize":
        module.V = V.float()
    y = torch.rand(5, d, generator=g) * 6 - 3
    delta = torch.randn(5, d, generator=g) * 0.1
    terms = module._loss_fn()(_FixedError(y, delta, 0.7), y, V=module.V)
    s = (hi - lo) / 6
    denorm = lambda a: (a.double().numpy() + 3) * s + lo  # noqa: E731
    coeff_error = (denorm(y + delta) - denorm(y)) @ V.numpy().T  # (5, m)
    w = loss_weight(terms.sigma.double(), 0.7).flatten().numpy()
    want = w * (coeff_error**2).sum(1) / (s**2).sum()
    np.testing.assert_allclose(terms.loss_basis.double().numpy(), want, rtol=1e-4)
    np.testing.assert_allclose(terms.loss.double().numpy(), want, rtol=1e-4)  # λ = 1
    np.testing.assert_allclose(terms.loss_alpha.double().numpy(), w * (delta.double().numpy() ** 2).mean(1), rtol=1e-4)
