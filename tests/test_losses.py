"""Tests of the losses L1-L5, including the paper's Remarks 1 and 2 (flat barriers)."""

from __future__ import annotations

import pytest
import torch

from flinn.errors import ArgumentError, ConfigError, FlinnError
from flinn.losses import (
    EPS2,
    LossWeights,
    controllability_loss,
    eps3_from_inputs,
    flinn_loss,
    increment_scale,
    input_bound_loss,
    one_step_loss,
    pole_magnitude_loss,
    shot_windows,
    trajectory_loss,
)
from flinn.models import DiscreteLinearModel, FLNet, ModelConfig

torch.set_num_threads(1)

SMALL = ModelConfig(
    alpha_hidden=(8,), beta_hidden=(8,), coupling_hidden=(8,), dtype="float64", blocks=2
)


def model_and_data(n: int = 3, dt: float = 5e-3) -> tuple[FLNet, torch.Tensor, torch.Tensor]:
    torch.manual_seed(0)
    model = FLNet(n, dt, SMALL)
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(4, 9, n, generator=gen, dtype=torch.float64) * torch.arange(1.0, n + 1)
    u = 3.0 + 2.0 * torch.randn(4, 9, generator=gen, dtype=torch.float64)
    model.from_data_statistics(x, u)
    return model, x, u


def grads(value: torch.Tensor, model: torch.nn.Module) -> list[torch.Tensor]:
    params = [p for p in model.parameters() if p.numel()]
    found = torch.autograd.grad(value, params, allow_unused=True, retain_graph=True)
    return [torch.zeros_like(p) if g is None else g for p, g in zip(params, found, strict=True)]


def test_trajectory_loss_weights() -> None:
    x = torch.zeros(2, 3, 2, dtype=torch.float64)
    x_hat = torch.ones(2, 3, 2, dtype=torch.float64) * torch.tensor([1.0, 2.0])
    # Per point: sum_i w_i e_i^2 = 4 * 1 + 1 * 4 = 8; mean over batch and steps.
    assert float(trajectory_loss(x_hat, x, (4.0, 1.0))) == pytest.approx(8.0, abs=1e-14)
    assert float(trajectory_loss(x_hat, x)) == pytest.approx(5.0, abs=1e-14)
    with pytest.raises(FlinnError, match="state_weights"):
        trajectory_loss(x_hat, x, (1.0, 1.0, 1.0))


def test_balanced_l1_keeps_the_value_and_weighs_every_step_alike() -> None:
    """The balanced L1 has the paper's value; its gradient is the sum over steps of each
    step's own gradient scaled by mean_k E_k / (m E_k), so a step with a 100x smaller error
    pulls as hard as one with a 100x larger."""
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(5, 4, 2, generator=gen, dtype=torch.float64)
    grow = torch.tensor([0.01, 0.1, 1.0, 10.0], dtype=torch.float64)[None, :, None]
    x_hat = (x + grow * torch.randn(5, 4, 2, generator=gen, dtype=torch.float64)).requires_grad_()
    plain = trajectory_loss(x_hat, x, (4.0, 1.0))
    balanced = trajectory_loss(x_hat, x, (4.0, 1.0), balance_horizons=True)
    assert float(balanced.detach()) == pytest.approx(float(plain.detach()), rel=1e-12)
    (g_plain,) = torch.autograd.grad(plain, x_hat)
    (g_bal,) = torch.autograd.grad(balanced, x_hat)
    per_step = (((x_hat - x) ** 2) * torch.tensor([4.0, 1.0])).sum(-1).mean(0).detach()
    weight = per_step.mean() / per_step  # the balanced gradient over the plain, per step
    torch.testing.assert_close(g_bal, g_plain * weight[None, :, None], rtol=1e-12, atol=0)

    # The loss's change when one step's errors grow by 1 %: the same for every step when
    # balanced, 10^6 times apart in the paper's L1 (the errors grow 1,000x over the window).
    def pull(g: torch.Tensor) -> torch.Tensor:
        return (g * (x_hat - x)).detach().sum(dim=(0, 2))

    torch.testing.assert_close(pull(g_bal), pull(g_bal).mean().expand(4), rtol=1e-10, atol=0)
    assert float(pull(g_plain)[-1] / pull(g_plain)[0]) > 1e5


def test_balance_horizons_is_a_boolean_left_out_of_configs_at_its_default() -> None:
    from flinn.training.config import TrainConfig

    assert "balance_horizons" not in TrainConfig().to_dict()["loss"]
    config = TrainConfig.from_dict({"loss": {"balance_horizons": True}})
    assert config.loss.balance_horizons is True
    assert TrainConfig.from_dict(config.to_dict()).loss.balance_horizons is True
    with pytest.raises(ConfigError, match="balance_horizons"):
        LossWeights(balance_horizons=1)  # type: ignore[arg-type]


def test_shot_windows_start_each_shot_at_its_measured_state() -> None:
    x = torch.arange(2 * 8 * 3, dtype=torch.float64).reshape(2, 8, 3)  # m = 7
    u = torch.arange(2 * 8, dtype=torch.float64).reshape(2, 8)
    xs, us = shot_windows(x, u, 3)  # shots 0..3 and 3..6 of each window; step 7 left out
    assert xs.shape == (4, 4, 3) and us.shape == (4, 4)
    assert torch.equal(xs[1], x[0, 3:7]) and torch.equal(xs[2], x[1, 0:4])
    assert torch.equal(us[3], u[1, 3:7])
    u3 = torch.stack([u, -u], dim=-1)  # several inputs: (batch, m + 1, inputs)
    _, us3 = shot_windows(x, u3, 3)
    assert us3.shape == (4, 4, 2) and torch.equal(us3[3], u3[1, 3:7])


def test_multiple_shooting_is_the_mean_of_the_long_shot_and_the_short_ones() -> None:
    model, x, u = model_and_data()  # windows of m = 8 steps
    single = flinn_loss(model, x, u, eps3=10.0)
    # A shot as long as the window (or longer) is the paper's L1.
    for length in (8, 9, 1000):
        same = flinn_loss(model, x, u, eps3=10.0, weights=LossWeights(shooting=length))
        assert float(same.l1.detach()) == float(single.l1.detach())
    shots = flinn_loss(model, x, u, eps3=10.0, weights=LossWeights(shooting=4))
    # The short shots by hand: each window's two shots, each from its own measured start.
    by_hand = []
    for start in (0, 4):
        r = model.rollout(x[:, start : start + 5], u[:, start : start + 5])
        by_hand.append(float(trajectory_loss(r.x_hat, x[:, start + 1 : start + 5]).detach()))
    one_shot = float(single.l1.detach())
    assert float(shots.l1.detach()) == pytest.approx((one_shot + sum(by_hand) / 2) / 2, rel=1e-12)
    assert float(shots.l1.detach()) != pytest.approx(one_shot, rel=1e-6)
    shots.total.backward()  # the short shots carry the graph
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)


def test_one_step_loss_with_a_prior_starts_newton_at_each_steps_state(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The one-step error's Newton inverse starts a sample from its root, at the step's
    measured state, and its value is that of Newton from the data's mean (the root is
    unique)."""
    import flinn.models.flnet as flnet_module
    from flinn.analytic import AnalyticLinearization
    from flinn.systems import C1

    torch.manual_seed(0)
    config = ModelConfig(prior="nominal:test", coupling_hidden=(8,), alpha_hidden=(8,))
    model = FLNet(2, 1e-3, config, prior=AnalyticLinearization(C1()))
    gen = torch.Generator().manual_seed(1)
    x = torch.cumsum(0.01 * torch.randn(4, 33, 2, generator=gen), dim=1) + torch.tensor([1.0, 0])
    u = torch.randn(4, 33, generator=gen)
    model.from_data_statistics(x.reshape(-1, 2), u.reshape(-1))
    v = model.rollout(x, u).v
    scale = increment_scale(x, model.dt)
    starts = []
    inverse = flnet_module.prior_inverse

    def spy(maps, w, guess, fallback=None):  # noqa: ANN001, ANN202
        starts.append(guess)
        return inverse(maps, w, guess, fallback)

    monkeypatch.setattr(flnet_module, "prior_inverse", spy)
    value = float(one_step_loss(model, x, v, scale).detach())
    ks = torch.arange(0, 32, 2)  # 16 evenly strided steps of the 32
    assert torch.equal(starts[-1], x[:, ks].to(starts[-1]))
    from_mean = model.phi_inverse
    monkeypatch.setattr(model, "phi_inverse", lambda z, guess=None: from_mean(z))
    assert value == pytest.approx(float(one_step_loss(model, x, v, scale).detach()), rel=1e-5)


def test_shooting_is_an_integer_left_out_of_configs_at_its_default() -> None:
    from flinn.training.config import TrainConfig

    assert "shooting" not in TrainConfig().to_dict()["loss"]
    config = TrainConfig.from_dict({"loss": {"shooting": 10}})
    assert TrainConfig.from_dict(config.to_dict()).loss.shooting == 10
    for bad in (-1, 2.5, True, "10"):
        with pytest.raises(ConfigError, match="shooting"):
            LossWeights(shooting=bad)  # type: ignore[arg-type]


def test_remark_1_l2_is_flat_when_controllable() -> None:
    linear = DiscreteLinearModel(4, 5e-3)  # float32, C3-like: det Gamma_0 ~ 1e-23
    with torch.no_grad():
        linear.delta_a.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(2))
    l2 = controllability_loss(linear, eps2=EPS2)
    assert float(l2.detach()) == pytest.approx(1.0 / EPS2, rel=1e-6)
    assert all(float(g.abs().max()) == 0.0 for g in grads(l2, linear))


def test_l2_pushes_back_when_controllability_collapses() -> None:
    linear = DiscreteLinearModel(2, 1e-3).double()
    with torch.no_grad():
        linear.delta_b[-1] = -0.99  # B_c = 0.01 e_n: ratio ~ 1e-4 < eps2
    ratio = float(linear.controllability_ratio().detach())
    assert ratio == pytest.approx(1e-4, rel=1e-2)
    l2 = controllability_loss(linear, eps2=1e-3)
    assert float(l2.detach()) == pytest.approx(1.0 / ratio, rel=1e-12)
    g_b = grads(l2, linear)[1]
    assert float(g_b[-1]) < 0.0  # increasing B_c[n] restores controllability


def test_remark_2_l3_is_flat_when_v_is_bounded() -> None:
    model, x, u = model_and_data()
    v = model.rollout(x, u).v
    bound = float(v.detach().abs().max())
    for eps3 in (10.0 * bound, bound):  # inside, and exactly at, the bound
        l3 = input_bound_loss(v, eps3)
        assert float(l3.detach()) == pytest.approx(eps3, rel=1e-14)
        assert all(float(g.abs().max()) == 0.0 for g in grads(l3, model))
    l3 = input_bound_loss(v, 0.1 * bound)
    assert max(float(g.abs().max()) for g in grads(l3, model)) > 0.0


def test_l4_measures_distance_of_det_a_from_one() -> None:
    linear = DiscreteLinearModel(2, 0.01).double()
    assert float(pole_magnitude_loss(linear).detach()) == 0.0
    with torch.no_grad():
        linear.delta_a.copy_(torch.diag(torch.tensor([-3.0, -1.0], dtype=torch.float64)))
    expected = 1.0 - float(torch.linalg.det(linear.A.detach()))
    assert float(pole_magnitude_loss(linear).detach()) == pytest.approx(expected, rel=1e-12)


def test_flinn_loss_combines_terms() -> None:
    model, x, u = model_and_data()
    eps3 = eps3_from_inputs(model, u)
    u_tilde = (u - model.u_norm.mean) / model.u_norm.std
    assert eps3 == pytest.approx(1.1 * float(u_tilde.abs().max()), rel=1e-12)
    w = LossWeights(a1=1.0, a2=0.1, a3=0.2, a4=0.3, a5=0.4)
    terms = flinn_loss(model, x, u, eps3=eps3, weights=w, state_weights=(4.0, 1.0, 4.0))
    expected = terms.l1 + 0.1 * terms.l2 + 0.2 * terms.l3 + 0.3 * terms.l4 + 0.4 * terms.l5
    assert float(terms.l5.detach()) > 0
    assert float((terms.total - expected).detach()) == pytest.approx(0.0, abs=1e-12)
    x_hat = model.predict(x, u)
    l1 = trajectory_loss(x_hat, x[:, 1:], (4.0, 1.0, 4.0))
    assert float((terms.l1 - l1).detach()) == pytest.approx(0.0, abs=1e-12)
    floats = terms.as_floats()
    assert set(floats) >= {"total", "l1", "l2", "l3", "l4", "l5", "controllability", "max_abs_v"}
    assert floats["controllability"] == pytest.approx(1.0, abs=1e-12)


def test_one_step_loss_matches_a_per_sample_loop() -> None:
    """L5 against its formula, evaluated sample by sample with the model's public maps."""
    model, x, u = model_and_data()
    model.requires_grad_(False)
    v = model.input_to_v(x[:, :-1], u[:, :-1])
    scale = increment_scale(x, model.dt)
    w = torch.tensor([4.0, 1.0, 2.0], dtype=torch.float64)
    total, count = 0.0, 0
    a, b = model.A, model.B[:, 0]
    for i in range(x.shape[0]):
        for k in range(x.shape[1] - 1):  # m = 8 < 16: every step is used
            z1 = a @ model.phi(x[i, k]) + b * v[i, k]
            err = (model.phi_inverse(z1) - x[i, k + 1]) / model.dt
            rate = (x[i, k + 1] - x[i, k]) / model.dt
            total += float((w * err**2 / (scale + rate**2)).sum())
            count += 1
    got = one_step_loss(model, x, v, scale, w).detach()
    assert float(got) == pytest.approx(total / count, rel=1e-10)
    rates = torch.diff(x, dim=1) / model.dt
    assert torch.allclose(scale, (rates**2).mean(dim=(0, 1)))


def test_one_step_loss_reaches_the_input_gain_and_a5_zero_is_the_paper_loss() -> None:
    """L5 trains beta (how the input acts in one step); with a5 = 0 it is not computed."""
    model, x, u = model_and_data()
    eps3 = eps3_from_inputs(model, u)
    terms = flinn_loss(model, x, u, eps3=eps3, weights=LossWeights(a1=0.0, a5=1.0))
    beta_grad = torch.autograd.grad(terms.l5, model.beta_net.net[-1].bias)[0]
    assert float(beta_grad.abs().sum()) > 0
    paper = flinn_loss(model, x, u, eps3=eps3)  # the default weights: a5 = 0
    assert float(paper.l5.detach()) == 0.0
    expected = paper.l1 + 1e-3 * paper.l2 + 1e-2 * paper.l3
    assert float((paper.total - expected).detach()) == pytest.approx(0.0, abs=1e-12)


def test_invalid_loss_settings() -> None:
    model, x, u = model_and_data()
    with pytest.raises(FlinnError, match="eps3"):
        flinn_loss(model, x, u, eps3=0.0)
    with pytest.raises(FlinnError, match="LossWeights.a2"):
        LossWeights(a2=-1.0)


def test_flinn_loss_l2_is_controllability_loss(monkeypatch: pytest.MonkeyPatch) -> None:
    """One L2: flinn_loss calls controllability_loss, with the same value and gradient."""
    import flinn.losses as losses

    model, x, u = model_and_data(n=2, dt=1e-3)
    with torch.no_grad():
        # B_c = 0.01 e_n: the controllability ratio collapses to ~1e-4, L2 is active
        model.linear.delta_b[-1] = -0.99 / model.linear.rate_scale
    calls: list[float] = []

    def spy(linear: DiscreteLinearModel, eps2: float = EPS2) -> torch.Tensor:
        calls.append(eps2)
        return controllability_loss(linear, eps2)

    monkeypatch.setattr(losses, "controllability_loss", spy)
    terms = losses.flinn_loss(model, x, u, eps3=10.0, eps2=1e-3)
    assert calls == [1e-3]
    direct = controllability_loss(model.linear, 1e-3)
    assert float(direct.detach()) > 1e3  # the barrier is active (ratio < eps2)
    assert float((terms.l2 - direct).detach()) == pytest.approx(0.0, abs=1e-12)
    for g_terms, g_direct in zip(grads(terms.l2, model), grads(direct, model), strict=True):
        assert torch.allclose(g_terms, g_direct, rtol=0, atol=1e-12)
    ratio = float(model.linear.controllability_ratio().detach())
    assert float(terms.controllability) == pytest.approx(ratio, rel=1e-12)


def test_loss_argument_errors_are_flinn_and_value_errors() -> None:
    model, x, u = model_and_data()
    with pytest.raises(ArgumentError, match="eps2"):
        controllability_loss(model.linear, eps2=0.0)
    with pytest.raises(ArgumentError, match="eps2"):
        flinn_loss(model, x, u, eps3=1.0, eps2=float("nan"))
    with pytest.raises(ArgumentError, match="margin"):
        eps3_from_inputs(model, u, margin=0.0)
    with pytest.raises(ConfigError, match="LossWeights.a1"):
        LossWeights(a1=True)  # a bool is not a weight (bool is an int in Python)
    with pytest.raises(ValueError, match="LossWeights.a4"):
        LossWeights(a4=float("inf"))
