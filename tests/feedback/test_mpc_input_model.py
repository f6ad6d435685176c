"""The MPC's input model along the horizon: ``u_k = alpha(xbar_k) + beta(xbar_k) v_k``
frozen on the predicted states, or its tangent ``+ d(alpha + beta v)/dx (x_k - xbar_k)``.

On hand-built exact maps with a state-dependent ``alpha`` and ``beta`` (phi = identity, the
discrete plant ``x[k+1] = A x + B (u - alpha(x)) / beta(x)``), the tangent QP is the
Gauss-Newton model of the true finite-horizon cost (its gradient at the guess is the cost's),
and its terminal weight is the Riccati solution of the plant linearised in ``(x, u)``."""

from __future__ import annotations

from dataclasses import replace

import control
import numpy as np
import pytest

from flinn.feedback.mpc import mpc_settings
from flinn.feedback.mpc_core import MPCCore, MPCSettings
from flinn.models import brunovsky_zoh

pytest.importorskip("daqp")

DT, Q, R = 0.1, np.diag([2.0, 0.5]), np.array([[0.3]])
A, B = brunovsky_zoh(2, DT)


class CurvedMaps:
    """``phi = identity``, ``alpha = 2 sin(x1) + 0.5 x2^2``, ``beta = 1 + 0.3 cos(x1)``."""

    m = 1

    def phi(self, x: np.ndarray) -> np.ndarray:
        return x.copy()

    def phi_inverse(self, z: np.ndarray) -> np.ndarray:
        return z.copy()

    def alpha_beta(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        alpha = 2.0 * np.sin(x[:, 0]) + 0.5 * x[:, 1] ** 2
        beta = 1.0 + 0.3 * np.cos(x[:, 0])
        return alpha[:, None], beta[:, None, None]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.eye(2), (len(x), 2, 2)).copy()


def core(input_model: str) -> MPCCore:
    settings = mpc_settings(2, DT, 1.0, Q, R, (-50.0, 50.0), None, None, None, (0,), 0.5, "daqp")
    return MPCCore(CurvedMaps(), A, B, replace(settings, input_model=input_model))


def true_cost(mpc: MPCCore, x0: np.ndarray, moves: np.ndarray) -> float:
    """The cost the QP models, on the exact maps: ``sum_{k>=1} |x_k|_Q^2 + sum_k |u_k|_R^2 +
    |z_N|_P^2`` (target the origin, where ``u_s = alpha(0) = 0``)."""
    maps, x, total = CurvedMaps(), x0.copy(), 0.0
    for k, v in enumerate(moves):
        if k:
            total += x @ Q @ x
        alpha, beta = maps.alpha_beta(x[None])
        u = alpha[0, 0] + beta[0, 0, 0] * v
        total += R[0, 0] * u**2
        x = A @ x + B[:, 0] * v
    return total + x @ mpc._p_term @ x


def qp_at_guess(mpc: MPCCore, x0: np.ndarray, guess: np.ndarray):  # noqa: ANN201
    mpc._start(1)
    mpc._guess = guess[None, :, None].copy()
    alpha, beta = mpc.maps.alpha_beta(x0[None])
    (programs, z_s) = mpc._programs(x0[None], x0[None], alpha, beta)
    assert np.allclose(z_s, 0.0, atol=1e-12)
    return programs[0][0]


@pytest.mark.parametrize("x0", [[0.8, -0.4], [-1.3, 0.9]])
def test_the_tangent_qp_has_the_true_costs_gradient_at_the_guess(x0: list[float]) -> None:
    x0 = np.asarray(x0)
    guess = 0.4 * np.sin(np.arange(10.0))  # ten moves, not an optimum
    gaps = {}
    for kind in ("tangent", "frozen"):
        mpc = core(kind)
        reference = np.zeros(10)
        for j, e in enumerate(1e-6 * np.eye(10)):  # the cost with this kind's terminal weight
            reference[j] = (true_cost(mpc, x0, guess + e) - true_cost(mpc, x0, guess - e)) / 2e-6
        qp = qp_at_guess(mpc, x0, guess)
        gradient = 2.0 * (qp.H @ guess + qp.f)  # the QP's objective is half the cost
        gaps[kind] = np.abs(gradient - reference).max() / np.abs(reference).max()
    assert gaps["tangent"] < 1e-6
    assert gaps["frozen"] > 1e-2  # the frozen map misses d alpha / dx: a different problem


def test_the_tangent_terminal_weight_is_the_plants_riccati_solution_in_x_and_u() -> None:
    # The plant linearised at the origin in (x, u): du = D dx + beta0 dv, D = (2, 0), beta0 = 1.3.
    d, beta0 = np.array([[2.0, 0.0]]), 1.3
    a_u, b_u = A - B @ d / beta0, B / beta0
    p_ref = control.dare(a_u, b_u, Q, R)[0]
    assert np.allclose(core("tangent")._p_term, p_ref, rtol=1e-6, atol=1e-8)
    assert not np.allclose(core("frozen")._p_term, p_ref, rtol=1e-2)


def test_an_export_written_before_the_input_model_froze_it() -> None:
    data = core("tangent").s.to_dict()
    assert data["input_model"] == "tangent"
    assert MPCSettings.from_dict(data).input_model == "tangent"
    del data["input_model"]
    assert MPCSettings.from_dict(data).input_model == "frozen"
