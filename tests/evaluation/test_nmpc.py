"""The nonlinear MPC of the true model (the anchor): it holds its limits on the plant."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flinn.errors import ControlError
from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.evaluation.nmpc import TrueModelNMPC, casadi_dynamics, equilibrium_input
from flinn.systems import C1, C2, C3, TwoLinkArm

pytest.importorskip("casadi")


def run(limit: float) -> tuple[np.ndarray, TrueModelNMPC]:
    x_lo, x_hi = np.array([-np.inf, -limit]), np.array([np.inf, limit])
    nmpc = TrueModelNMPC(
        C1(),
        1e-3,
        25,
        8,
        np.diag([10.0, 1.0]),
        np.array([[0.1]]),
        (-2.0, 2.0),
        x_lo,
        x_hi,
        np.zeros(2),
    )
    result = simulate_closed_loop(C1(), nmpc, np.array([[3.0, 0.0]]), 0.6)
    assert np.abs(result.u).max() <= 2.0 + 1e-9
    assert nmpc.failures == 0 and len(nmpc.solve_seconds) == 25
    return result.x[0], nmpc


def test_the_nonlinear_mpc_holds_input_and_state_limits_on_c1() -> None:
    free, _ = run(np.inf)
    limited, _ = run(0.8)
    assert np.abs(free[:, 1]).max() > 1.0  # without the limit the speed reaches 1.07
    # With it the limit holds on the plant to the prediction's accuracy (RK4 at 10 ms).
    assert np.abs(limited[:, 1]).max() <= 0.8 + 1e-3
    assert limited[-1, 0] < 2.6  # and it still moves towards the target


def test_only_known_systems_have_a_casadi_model() -> None:
    with pytest.raises(ControlError, match="no CasADi model of the system 'c2'"):
        casadi_dynamics(C2())


@pytest.mark.parametrize("system", [C3(), TwoLinkArm()], ids=["c3", "arm"])
def test_the_casadi_models_are_the_systems(system) -> None:  # noqa: ANN001
    import casadi as ca

    f = casadi_dynamics(system)
    xs, us = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    rhs = ca.Function("f", [xs, us], [f(xs, us)])
    rng = np.random.default_rng(1)
    x = rng.uniform(-2, 2, (5, system.n))
    u = rng.uniform(-3, 3, (5, system.m))
    xt = torch.as_tensor(x)
    expected = system.f(xt).numpy() + (system.G(xt).numpy() @ u[..., None])[..., 0]
    got = np.stack([np.asarray(rhs(xi, ui)).reshape(-1) for xi, ui in zip(x, u, strict=True)])
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_the_arm_nmpc_has_two_inputs_and_holds_their_limits() -> None:
    arm = TwoLinkArm()
    x_eq = np.array([-1.2, 0.5, 0.0, 0.0])
    u_eq = equilibrium_input(arm, x_eq)
    nmpc = TrueModelNMPC(
        arm, 5e-3, 10, 5, np.eye(4), np.eye(2) * 0.1, (-12.0, 12.0),
        np.full(4, -np.inf), np.full(4, np.inf), x_eq,
    )  # fmt: skip
    result = simulate_closed_loop(arm, nmpc, x_eq[None] + [[0.3, -0.3, 0.0, 0.0]], 1.0)
    assert result.u.shape[-1] == 2 and np.abs(result.u).max() <= 12.0 + 1e-9
    assert nmpc.failures == 0
    assert np.abs(result.x[0, -1, :2] - x_eq[:2]).max() < 0.5 * 0.3  # the angles approach
    assert np.allclose(u_eq, arm.bias_torques(torch.as_tensor(x_eq)[None])[0].numpy())


def test_a_warm_started_solve_is_the_cold_solve_in_fewer_iterations() -> None:
    def nmpc() -> TrueModelNMPC:
        return TrueModelNMPC(
            C1(), 1e-3, 25, 8, np.diag([10.0, 1.0]), np.array([[0.1]]), (-2.0, 2.0),
            np.array([-np.inf, -0.8]), np.array([np.inf, 0.8]), np.zeros(2),
        )  # fmt: skip

    warm = nmpc()
    result = simulate_closed_loop(C1(), warm, np.array([[3.0, 0.0]]), 0.075)  # 3 solves
    cold = nmpc()
    cold.reset(1)
    u_cold = cold(result.x[:, 50])  # the third solve's state, from scratch
    assert np.allclose(result.u[0, 50], u_cold, atol=1e-6)
    assert warm.iterations[2] < cold.iterations[0]
    assert warm.failures == cold.failures == 0
