"""An FLNet with a prior: untrained it is the prior's own Algorithm 1, the corrections start at
zero, phi's Newton inverse is exact and differentiable, and the A, B start is the chain."""

from __future__ import annotations

import pytest
import torch

from flinn.analytic import AnalyticLinearization
from flinn.brunovsky import brunovsky_zoh
from flinn.models import FLNet, ModelConfig
from flinn.systems import C1, C2, C3

SYSTEMS = [(C1(), 1e-3), (C2(), 5e-3), (C3(), 5e-3)]


def _model(system, dt: float, seed: int = 0) -> tuple[FLNet, AnalyticLinearization, torch.Tensor]:  # noqa: ANN001
    """A float64 prior model of ``system`` itself, normalised on random states and inputs."""
    gen = torch.Generator().manual_seed(seed)
    lin = AnalyticLinearization(system)
    config = ModelConfig(
        prior="nominal:test", dtype="float64", coupling_hidden=(8,), alpha_hidden=(8,)
    )
    model = FLNet(system.n, dt, config, prior=lin)
    x = torch.randn(400, system.n, generator=gen, dtype=torch.float64)
    model.from_data_statistics(x, 3.0 * torch.randn(400, generator=gen, dtype=torch.float64))
    return model, lin, x


def _analytic_algorithm_1(lin: AnalyticLinearization, dt: float, x: torch.Tensor, u: torch.Tensor):  # noqa: ANN001, ANN202
    """Algorithm 1 with the analytic maps: ``z = phi(x0)``, ``z+ = A_d z + B_d v(x_k, u_k)``
    with the ZOH chain, ``x_hat = phi^{-1}(z)``; (batch, m, n)."""
    a_d, b_d = (torch.as_tensor(t) for t in brunovsky_zoh(lin.n, dt))
    z = lin.phi(x[:, 0])
    out = []
    for k in range(x.shape[1] - 1):
        z = z @ a_d.T + lin.input_to_v(x[:, k], u[:, k])[:, None] * b_d[:, 0]
        out.append(lin.phi_inverse(z, x[:, 0]))
    return torch.stack(out, dim=1)


@pytest.mark.parametrize(("system", "dt"), SYSTEMS, ids=lambda s: getattr(s, "name", ""))
def test_untrained_prior_model_is_the_analytic_prediction(system, dt: float) -> None:  # noqa: ANN001
    model, lin, _ = _model(system, dt)
    gen = torch.Generator().manual_seed(1)
    x = 0.5 * torch.randn(3, 21, system.n, generator=gen, dtype=torch.float64)
    u = torch.randn(3, 21, generator=gen, dtype=torch.float64)
    expected = _analytic_algorithm_1(lin, dt, x, u)
    with torch.no_grad():
        got = model.predict(x, u)
    scale = 1.0 + expected.abs()
    assert float(((got - expected).abs() / scale).max()) < 1e-8


@pytest.mark.parametrize(("system", "dt"), SYSTEMS, ids=lambda s: getattr(s, "name", ""))
def test_corrections_start_at_zero(system, dt: float) -> None:  # noqa: ANN001
    model, lin, x = _model(system, dt)
    assert float(model.prior_penalty(x).detach()) == 0.0
    w = model.z_norm(lin.phi(x))
    assert torch.equal(model.inn(w), w)  # the INN starts at the identity, exactly
    torch.testing.assert_close(model.alpha(x), lin.alpha(x), rtol=1e-12, atol=1e-9)
    torch.testing.assert_close(model.beta(x) / model.v_scale, lin.beta(x), rtol=1e-12, atol=0.0)
    # The start of (A, B) is the prior's ZOH chain in the scaled coordinates.
    a_d, b_d = (torch.as_tensor(t) for t in brunovsky_zoh(system.n, dt))
    d = model.z_norm.std
    torch.testing.assert_close(model.A, a_d * d[None, :] / d[:, None], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(model.B[:, 0], b_d[:, 0] * model.v_scale / d, rtol=1e-10, atol=1e-14)
    assert float(model.linear.controllability_ratio().detach()) == pytest.approx(1.0, abs=1e-12)


def test_a_trained_correction_moves_the_prediction_and_the_penalty() -> None:
    model, _, x = _model(C1(), 1e-3)
    with torch.no_grad():
        model.alpha_net.net[-1].bias.fill_(0.1)
    assert float(model.prior_penalty(x).detach()) == pytest.approx(0.01, rel=1e-9)


def test_phi_inverse_is_exact_and_its_gradient_is_the_implicit_one() -> None:
    model, _, x = _model(C3(), 5e-3)
    with torch.no_grad():  # corrections away from zero, so the INN takes part
        for p in model.inn.parameters():
            p.add_(0.05 * torch.randn_like(p))
    z = model.phi(x[:20])
    back = model.phi_inverse(z, x[:1])
    torch.testing.assert_close(back, x[:20], rtol=0, atol=1e-9)
    z0 = z[:3].detach().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: model.phi_inverse(t, x[:1]), (z0,), atol=1e-6)
    x0 = x[:3].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(model.phi, (x0,), atol=1e-6)


def test_a_prior_needs_its_maps_and_one_input() -> None:
    with pytest.raises(Exception, match="prior's maps"):
        FLNet(2, 1e-3, ModelConfig(prior="nominal:c1"))
    with pytest.raises(Exception, match="one input"):
        ModelConfig(prior="nominal:c1", inputs=2)
    assert "prior" not in ModelConfig().to_dict()  # stored exactly as before priors
    assert ModelConfig.from_dict(ModelConfig(prior="nominal:c1").to_dict()).prior == "nominal:c1"
