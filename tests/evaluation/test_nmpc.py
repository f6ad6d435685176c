"""The nonlinear MPC of the true model (the anchor): it holds its limits on the plant."""

from __future__ import annotations

import numpy as np
import pytest

from flinn.errors import ControlError
from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.evaluation.nmpc import TrueModelNMPC, casadi_dynamics
from flinn.systems import C1, C2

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
