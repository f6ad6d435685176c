"""Constrained MPC through a learned linearisation, on a hand-built exact linear model
(phi = identity, alpha = 0, beta = 1): LQR away from the limits, the constrained optimum at
them, the fallback when the limits cannot be met, loops kept apart."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.optimize
import torch

from flinn.errors import ControlError
from flinn.feedback import ControllableFLNet, LinearizingController
from flinn.feedback.mpc import MPCController
from flinn.models import ModelConfig, brunovsky_zoh

pytest.importorskip("daqp")
torch.set_num_threads(1)

DT = 0.1
Q, R = np.diag([1.0, 0.5]), 0.2


def identity_flnet(dt: float = DT) -> ControllableFLNet:
    """A float64 n = 2 FLNet set by hand: ``phi(x) = x``, ``alpha = 0``, ``beta = 1`` and
    ``(A, B)`` the double integrator's zero-order hold at ``dt`` (its initial chain)."""
    config = ModelConfig(dtype="float64", alpha_hidden=(), beta_hidden=(), coupling_hidden=(8,))
    model = ControllableFLNet(2, dt, config)
    with torch.no_grad():
        for net in model.inn.blocks[0].nets:  # s_i = t_i = 0: the coupling is the identity
            net.net[-1].weight.zero_()
            net.net[-1].bias.zero_()
        model.alpha_net.net[-1].weight.zero_()
        model.alpha_net.net[-1].bias.zero_()
        model.beta_net.net[-1].weight.zero_()
        model.beta_net.net[-1].bias.fill_(1.0)
    return model


def step_plant(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    a, b = brunovsky_zoh(2, DT)
    return x @ a.T + np.outer(u, b[:, 0])


def test_the_hand_built_model_is_the_linear_plant() -> None:
    model = identity_flnet()
    x = torch.tensor([[0.3, -2.0]], dtype=torch.float64)
    with torch.no_grad():
        assert torch.allclose(model.phi(x), x, atol=1e-14)
        assert float(model.alpha(x)) == 0.0 and float(model.beta(x)) == 1.0
    assert np.allclose(model.A.detach().numpy(), brunovsky_zoh(2, DT)[0], atol=1e-12)


def test_away_from_the_limits_the_mpc_is_the_lqr() -> None:
    a, b = brunovsky_zoh(2, DT)
    k_pc, _, _ = control.dlqr(a, b, Q, R)
    mpc = MPCController(identity_flnet(), 1.0, Q, R, u_limits=100.0)
    x0 = np.array([[1.0, -0.5], [-0.3, 0.8]])
    mpc.reset(2)
    x = x0
    for _ in range(15):  # the loop itself: the disturbance estimate stays zero
        u = mpc(x)
        assert np.allclose(u, -(x @ k_pc.T)[:, 0], rtol=0, atol=1e-8)
        assert not mpc.last_flags.fallback.any() and not mpc.last_flags.saturated.any()
        x = step_plant(x, u)


def constrained_optimum(x0: np.ndarray, moves: int, u_max: float) -> np.ndarray:
    """The finite-horizon problem solved independently: the moves ``(N,)`` minimising
    ``sum x'Qx + R u^2 + x_N' P x_N`` with ``|u| <= u_max``, by SLSQP on the simulated cost."""
    a, b = brunovsky_zoh(2, DT)
    p = control.dare(a, b, Q, R)[0]

    def cost(u: np.ndarray) -> float:
        x, total = x0.copy(), 0.0
        for k in range(moves):
            total += x @ Q @ x + R * u[k] ** 2
            x = a @ x + b[:, 0] * u[k]
        return total + x @ p @ x

    res = scipy.optimize.minimize(
        cost,
        np.zeros(moves),
        method="SLSQP",
        bounds=[(-u_max, u_max)] * moves,
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert res.success
    return res.x


def test_at_the_limits_the_mpc_is_the_constrained_optimum() -> None:
    u_max = 0.4
    mpc = MPCController(identity_flnet(), 1.0, Q, R, u_limits=u_max)
    x0 = np.array([3.0, 0.0])
    u = mpc(x0[None])
    reference = constrained_optimum(x0, mpc.moves, u_max)
    assert abs(reference[0]) == pytest.approx(u_max, abs=1e-6)  # the limit binds
    assert u[0] == pytest.approx(reference[0], abs=1e-6)
    assert bool(mpc.last_flags.saturated[0])
    # The LQR would ask for more than the limit: the constraint changed the answer.
    k_pc = control.dlqr(*brunovsky_zoh(2, DT), Q, R)[0]
    assert abs(float((k_pc @ x0)[0])) > 2 * u_max
    # And the whole predicted trajectory is the constrained one (within SLSQP's tolerance).
    a, b = brunovsky_zoh(2, DT)
    x, path = x0.copy(), []
    for uk in reference:
        x = a @ x + b[:, 0] * uk
        path.append(x)
    assert np.allclose(mpc.predicted_states[0], np.array(path), atol=1e-4)


def test_a_state_limit_holds_in_closed_loop() -> None:
    # The speed limit |x2| <= 0.5 binds on the way from x1 = 3 to the origin.
    mpc = MPCController(identity_flnet(), 1.0, Q, R, u_limits=1.0, x_limits={1: 0.5})
    free = MPCController(identity_flnet(), 1.0, Q, R, u_limits=1.0)
    x = y = np.array([[3.0, 0.0]])
    peak_limited = peak_free = 0.0
    for _ in range(120):
        x, y = step_plant(x, mpc(x)), step_plant(y, free(y))
        assert not mpc.last_flags.fallback.any()
        peak_limited, peak_free = max(peak_limited, abs(x[0, 1])), max(peak_free, abs(y[0, 1]))
    assert peak_free > 0.6  # without the limit the loop would exceed it
    assert peak_limited <= 0.5 + 1e-9
    assert np.abs(x).max() < 0.05


def test_infeasible_limits_fall_back_to_the_safe_linear_law() -> None:
    model = identity_flnet()
    # |x1| <= 0.1 cannot be reached in one move from x1 = 3 with |u| <= 0.2.
    mpc = MPCController(model, 1.0, Q, R, u_limits=0.2, x_limits={0: (-0.1, 0.1)}, x_eq=[0, 0])
    safe = LinearizingController(model, lqr=(Q, R), integral=False, u_limit=0.2)
    x = np.array([[3.0, 1.0], [0.05, 0.0]])
    u = mpc(x)
    assert mpc.last_flags.fallback.tolist() == [True, False]
    assert np.isfinite(u).all()
    assert u[0] == pytest.approx(float(safe(x[:1])[0]), abs=1e-12)
    assert np.allclose(mpc.K, safe.K, rtol=1e-9, atol=0)


def test_reset_keeps_parallel_loops_apart() -> None:
    model = identity_flnet()
    x0 = np.array([[3.0, 0.0], [-1.0, 2.0], [0.2, -0.1]])

    def run(ctrl: MPCController, x: np.ndarray, steps: int = 20) -> np.ndarray:
        ctrl.reset(len(x))
        inputs = []
        for _ in range(steps):
            u = ctrl(x)
            inputs.append(u)
            x = step_plant(x, u + 0.05)  # an input disturbance: the estimate has work to do
        return np.array(inputs).T

    mpc = MPCController(model, 0.8, Q, R, u_limits=0.5, period=0.2)
    together = run(mpc, x0)
    alone = np.vstack([run(mpc, x0[i : i + 1]) for i in range(3)])
    assert np.allclose(together, alone, rtol=0, atol=1e-10)
    assert np.allclose(run(mpc, x0), together, rtol=0, atol=1e-12)  # reset forgets all
    with pytest.raises(ControlError, match="call reset"):
        mpc(x0[:2])


@pytest.mark.parametrize("model", ["input", "state"])
def test_it_is_offset_free_under_a_constant_input_disturbance(model: str) -> None:
    mpc = MPCController(
        identity_flnet(),
        1.0,
        Q,
        R,
        u_limits=1.0,
        x_eq=[1.0, 0.0],
        disturbance=model,
        disturbance_time=0.3,
    )
    x = np.array([[0.0, 0.0]])
    for _ in range(150):
        x = step_plant(x, mpc(x) - 0.3)
    assert abs(x[0, 0] - 1.0) < 1e-6 and abs(x[0, 1]) < 1e-6


def test_period_holds_the_input_between_solves() -> None:
    mpc = MPCController(identity_flnet(), 1.2, Q, R, u_limits=1.0, period=0.3)
    assert mpc.moves == 4 and mpc.settings.period == 3
    x, inputs, solved = np.array([[2.0, 0.0]]), [], []
    for _ in range(9):
        inputs.append(float(mpc(x)[0]))
        solved.append(mpc.last_step.solved)
        x = step_plant(x, np.array([inputs[-1]]))
    assert solved == [True, False, False] * 3
    assert inputs[0] == inputs[1] == inputs[2] and inputs[3] == inputs[4] == inputs[5]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"horizon_s": 0.25}, "horizon_s must be a positive whole number of periods"),
        ({"period": 0.15}, "period must be a positive whole number of model periods"),
        ({"R": 0.0}, "R must be positive definite"),
        ({"Q": np.eye(3)}, r"Q must be a finite \(2, 2\) matrix"),
        ({"x_limits": {2: 1.0}}, "state index must be in 0..1"),
        ({"x_limits": {0: (1.0, -1.0)}}, "needs lo < hi"),
        ({"x_eq": [2.0, 0.0], "x_limits": {0: 1.0}}, "violates x_limits"),
        ({"solver": "cplex"}, "solver must be one of daqp, osqp, proxsuite"),
        ({"input_model": "exact"}, "input_model must be 'frozen' or 'tangent'"),
    ],
)
def test_mistakes_are_refused_in_one_line(kwargs: dict, message: str) -> None:
    args = {"horizon_s": 1.0, "Q": Q, "R": R, "u_limits": 1.0, **kwargs}
    with pytest.raises(ControlError, match=message):
        MPCController(identity_flnet(), **args)


def test_a_missing_solver_is_one_line_naming_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(__import__("sys").modules, "daqp", None)  # import daqp now fails
    with pytest.raises(ControlError, match=r"not installed: pip install 'flinn\[mpc\]'"):
        identity_flnet().mpc(1.0, Q, R, 1.0)


def test_model_mpc_is_the_controller() -> None:
    mpc = identity_flnet().mpc(1.0, Q, R, 0.5, x_limits={1: 2.0}, period=0.2)
    assert isinstance(mpc, MPCController) and mpc.moves == 5 and mpc.u_bounds == (-0.5, 0.5)


def test_hold_v_keeps_the_move_and_hold_u_the_input_between_solves() -> None:
    """With a state-dependent ``alpha``, ``hold="v"`` applies ``alpha(x) + beta(x) v`` with
    the solve's ``v`` at every sample of the move (what the prediction assumes); ``"u"``
    holds the input of the solve's sample."""
    model = identity_flnet()
    with torch.no_grad():
        model.alpha_net.net[-1].weight.fill_(0.3)  # alpha depends on x; beta stays 1
    for hold in ("u", "v"):
        mpc = MPCController(model, 1.2, Q, R, u_limits=10.0, period=0.3, hold=hold)
        x, inputs, moves = np.array([[2.0, 0.0]]), [], []
        for _ in range(6):
            u = mpc(x)
            with torch.no_grad():
                alpha = float(model.alpha(torch.as_tensor(x)).reshape(-1)[0])
            inputs.append(float(u[0]))
            moves.append(float(u[0]) - alpha)  # beta = 1: v = u - alpha(x)
            x = step_plant(x, u)
        held = inputs if hold == "u" else moves
        assert held[0] == pytest.approx(held[1], abs=1e-12) == pytest.approx(held[2], abs=1e-12)
        assert held[3] == pytest.approx(held[5], abs=1e-12)
        other = moves if hold == "u" else inputs
        assert abs(other[0] - other[2]) > 1e-3  # alpha(x) moved: the other one did not hold
