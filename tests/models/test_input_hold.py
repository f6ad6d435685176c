"""Algorithm 1 with a first-order hold of v (``ModelConfig.input_hold = "foh"``): the ramp
matrix is the hold's integral, the response is the step-by-step recursion, and on data that
hold u the ramp follows the exact linearization's v where the zero-order hold does not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import torch

from flinn.analytic import AnalyticLinearization
from flinn.errors import ConfigError
from flinn.generation import simulate_experiment
from flinn.models import FLNet, ModelConfig
from flinn.models.linear import DiscreteLinearModel
from flinn.systems import C1
from flinn.training import load_checkpoint, save_checkpoint


def _linear(indices: tuple[int, ...] | None, seed: int = 0) -> DiscreteLinearModel:
    gen = torch.Generator().manual_seed(seed)
    lin = DiscreteLinearModel(3, 0.05, rate_scale=1.0, indices=indices).double()
    with torch.no_grad():
        lin.delta_a.copy_(torch.randn(lin.delta_a.shape, generator=gen, dtype=torch.float64))
        lin.delta_b.copy_(0.3 * torch.randn(lin.delta_b.shape, generator=gen, dtype=torch.float64))
    return lin


@pytest.mark.parametrize("indices", [None, (2, 1)], ids=["one input", "two inputs"])
def test_ramp_matrix_is_the_first_order_hold_integral(indices: tuple[int, ...] | None) -> None:
    lin = _linear(indices)
    a_c, b_c = (t.detach().numpy() for t in lin.continuous())
    dt = lin.dt
    expected, _ = scipy.integrate.quad_vec(
        lambda s: scipy.linalg.expm(a_c * (dt - s)) @ b_c * (s / dt), 0.0, dt, epsabs=1e-14
    )
    np.testing.assert_allclose(lin.ramp_matrix().detach().numpy(), expected, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("indices", [None, (2, 1)], ids=["one input", "two inputs"])
def test_response_with_a_ramp_is_the_step_by_step_recursion(indices: tuple | None) -> None:
    lin = _linear(indices, seed=1)
    m = lin.m
    gen = torch.Generator().manual_seed(2)
    shape = (4, 300) if m == 1 else (4, 300, m)  # 300 steps: the blocked form too
    v, ramp = (torch.randn(shape, generator=gen, dtype=torch.float64) for _ in range(2))
    z0 = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    a, b = lin.matrices()
    b1 = lin.ramp_matrix()
    z, expected = z0, []
    for k in range(v.shape[1]):
        vk, rk = (t[:, k].reshape(4, m) for t in (v, ramp))
        z = z @ a.T + vk @ b.T + rk @ b1.T
        expected.append(z)
    got = lin.response(z0, v, ramp=ramp)
    torch.testing.assert_close(got, torch.stack(expected, dim=1), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(lin.response(z0, v, ramp=torch.zeros_like(v)), lin.response(z0, v))


def _c1_exact_model(hold: str) -> tuple[FLNet, torch.Tensor, torch.Tensor]:
    """C1's exact linearization as an untrained prior model, and C1 data sampled with u held
    (the paper's excitation, 6 trajectories of 1 s)."""
    system = C1()
    data = simulate_experiment(system, trajectories=6, duration=1.0, seed=3).dataset
    x, u = torch.tensor(data.x), torch.tensor(data.u)
    config = ModelConfig(prior="nominal:test", dtype="float64", input_hold=hold)
    model = FLNet(system.n, data.dt, config, prior=AnalyticLinearization(system))
    model.from_data_statistics(x.reshape(-1, 2), u.reshape(-1))
    return model, x, u


def test_the_ramp_follows_v_where_the_hold_does_not() -> None:
    """On C1 sampled with u held, the exact linearization in Algorithm 1 predicts a second
    ahead at least 10x better with the ramp than with the hold (here about 110x)."""
    errors = {}
    for hold in ("zoh", "foh"):
        model, x, u = _c1_exact_model(hold)
        with torch.no_grad():
            errors[hold] = float((model.predict(x, u) - x[:, 1:]).abs().mean())
    assert errors["foh"] < 0.1 * errors["zoh"]
    # The same model predicts with the zero-order hold when asked.
    with torch.no_grad():
        asked = float((model.predict(x, u, hold="zoh") - x[:, 1:]).abs().mean())
    assert asked == pytest.approx(errors["zoh"], rel=1e-12)


def test_input_hold_is_checked_and_stored_only_when_not_the_default(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="input_hold"):
        ModelConfig(input_hold="linear")
    assert "input_hold" not in ModelConfig().to_dict()  # stored as before the key existed
    config = ModelConfig(input_hold="foh", alpha_hidden=(8,), beta_hidden=(8,))
    assert ModelConfig.from_dict(config.to_dict()) == config
    model = FLNet(2, 0.01, config)
    model.from_data_statistics(torch.randn(50, 2), torch.randn(50))
    save_checkpoint(tmp_path / "m.safetensors", model, {"epoch": 0})
    loaded = load_checkpoint(tmp_path / "m.safetensors").model
    assert loaded.config.input_hold == "foh"
    x, u = torch.randn(3, 20, 2), torch.randn(3, 20)
    with torch.no_grad():
        assert torch.equal(loaded.predict(x, u), model.predict(x, u))
        assert not torch.equal(loaded.predict(x, u, hold="zoh"), model.predict(x, u))
    with pytest.raises(Exception, match="hold"):
        model.predict(x, u, hold="ramp")
