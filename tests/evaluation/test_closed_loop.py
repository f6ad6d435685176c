"""Closed-loop simulation under a held (ZOH) controller, convergence times, the study and plot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg
import torch

from flinn import FLNet  # the model flinn hands out: the network with .controller
from flinn.errors import ControlError, FlinnError
from flinn.evaluation.closed_loop import (
    ClosedLoopDiverged,
    ClosedLoopResult,
    closed_loop_study,
    convergence_time,
    plot_closed_loop,
    simulate_closed_loop,
)
from flinn.feedback import poles_from_continuous
from flinn.models import ModelConfig
from flinn.systems import C1, FunctionSystem

torch.set_num_threads(1)

DT = 0.01
# u = F x places C1's Jacobian at 0, [[d2, 1], [0, 0]] + e2 F, at s = -1, -2:
# s^2 + (k2 - d2) s + (k1 - d2 k2) = s^2 + 3 s + 2 with F = -(k1, k2).
_D2 = C1().d2
_K2 = 3.0 + _D2
F_C1 = np.array([[-(2.0 + _D2 * _K2), -_K2]])


def zoh(a_c: np.ndarray, b_c: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``x' = a_c x + b_c u``."""
    n = a_c.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n:] = a_c, b_c
    e = scipy.linalg.expm(aug * dt)
    return e[:n, :n], e[:n, n:]


def c1_jacobian_model(dt: float = DT) -> FLNet:
    """A stand-in for a learned C1 model, exact to first order at the origin.

    ``phi(x) = x``, ``alpha(x) = F x``, ``beta = 1`` and ``(A, B)`` the ZOH of C1's Jacobian
    at 0 under ``u = F x + v``: ``A`` is stable (poles exp(-dt), exp(-2 dt)), as the paper's
    learned ``A`` typically is, so ``v = 0`` already converges locally.
    """
    model = FLNet(2, dt, ModelConfig(dtype="float64", alpha_hidden=(), beta_hidden=()))
    a_c = np.array([[_D2, 1.0], [0.0, 0.0]]) + np.array([[0.0], [1.0]]) @ F_C1
    with torch.no_grad():
        for net in model.inn.blocks[0].nets:  # s_i = t_i = 0: the identity
            net.net[-1].weight.zero_()
            net.net[-1].bias.zero_()
        model.alpha_net.net[-1].weight.copy_(torch.as_tensor(F_C1))
        model.alpha_net.net[-1].bias.zero_()
        model.beta_net.net[-1].weight.zero_()
        model.beta_net.net[-1].bias.fill_(1.0)
        # A = expm(A_c dt) with A_c = shift + rate_scale * delta_a; B_c = e2 already.
        scale = model.linear.rate_scale
        model.linear.delta_a.copy_(torch.as_tensor((a_c - np.diag([1.0], 1)) / scale))
    x = torch.randn(5, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert torch.equal(model.phi(x), x)
    a, b = zoh(a_c, np.array([[0.0], [1.0]]), dt)
    assert np.allclose(model.A.detach().numpy(), a, rtol=0, atol=1e-12)
    assert np.allclose(model.B.detach().numpy(), b, rtol=0, atol=1e-12)
    return model


def chain() -> FunctionSystem:
    """``x1' = x2``, ``x2' = u``."""

    def f(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([x[:, 1], torch.zeros_like(x[:, 0])], dim=1)

    def g(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])], dim=1)

    return FunctionSystem(f, g, dim=2, name="chain")


SMALL_X0 = np.array([[0.5, 0.5], [-0.5, 0.5], [0.5, -0.5], [-0.4, -0.3], [0.2, 0.0]])


# -- simulate_closed_loop ------------------------------------------------------------------


def test_input_is_held_over_each_period() -> None:
    # u[k] = -x1[k] held: the chain's exact sampled loop is x[k+1] = (Ad - Bd e1^T) x[k]
    # (RK4 is exact here: piecewise quadratic solutions).
    ad, bd = zoh(np.diag([1.0], 1), np.array([[0.0], [1.0]]), 0.1)
    result = simulate_closed_loop(chain(), lambda x: -x[:, 0], [[1.0, 0.0], [0.0, 1.0]], 2.0, 0.1)
    assert result.x.shape == (2, 21, 2) and result.u.shape == (2, 21)
    assert np.allclose(result.times, 0.1 * np.arange(21), rtol=0, atol=1e-15)
    closed = ad - bd @ np.array([[1.0, 0.0]])
    expected = np.stack([np.linalg.matrix_power(closed, k) for k in range(21)])  # (K+1, 2, 2)
    assert np.allclose(result.x, np.einsum("kij,nj->nki", expected, result.x[:, 0]), atol=1e-12)
    assert np.allclose(result.u, -result.x[:, :, 0], rtol=0, atol=0)


def test_v_zero_on_c1_converges() -> None:
    # C1 with u = 0 is not locally stable at the origin (from x2 < 0 it leaves for
    # (x1, x2) ~ (-2.32, -pi)); the paper's "before" case is u = alpha(x) of a model whose
    # A is stable, here the Jacobian model's.
    model = c1_jacobian_model()
    result = simulate_closed_loop(C1(), model.controller(), SMALL_X0, 8.0, substeps=4)
    final = np.abs(result.x[:, -1]).max(axis=1)
    # Slowest mode exp(-t): 8 s shrinks |x| <= ~1.5 by ~3e-4 (the fast mode and the
    # small cubic terms only help); 1e-2 leaves a wide margin.
    assert (final < 1e-2).all()
    assert np.isfinite(convergence_time(result, (0.0, 0.0), 0.05)).all()


def test_simulate_errors_and_divergence() -> None:
    system = chain()
    cubic = FunctionSystem(lambda x: x**3, lambda x: torch.ones_like(x), dim=2, name="cubic")
    # x' = x^3 from 10 escapes to infinity at t = 1 / 200 s, inside the first period.
    blew_up = r"trajectories \[0\] \(of 1\) blew up \(NaN/inf\) in the period \[0, 0.1\] s"
    with pytest.raises(ClosedLoopDiverged, match=blew_up):
        simulate_closed_loop(cubic, lambda x: x[:, 0] * 0.0, [[10.0, 0.0]], 1.0, 0.1)
    with pytest.raises(ClosedLoopDiverged, match="non-finite input"):
        simulate_closed_loop(system, lambda x: 1e300 * x[:, 1], [[1.0, 1.0]], 1.0, 0.1)
    with pytest.raises(ClosedLoopDiverged, match="non-finite input"):
        simulate_closed_loop(system, lambda x: x[:, 0] / 0.0, [[0.0, 0.0]], 1.0, 0.1)
    with pytest.raises(FlinnError, match="shape"):
        simulate_closed_loop(system, lambda x: x, [[1.0, 0.0]], 1.0, 0.1)
    with pytest.raises(FlinnError, match="whole number"):
        simulate_closed_loop(system, lambda x: x[:, 0], [[1.0, 0.0]], 1.05, 0.1)
    with pytest.raises(FlinnError, match="x0"):
        simulate_closed_loop(system, lambda x: x[:, 0], [1.0, 0.0], 1.0, 0.1)
    with pytest.raises(FlinnError, match="dt is required"):
        simulate_closed_loop(system, lambda x: x[:, 0], [[1.0, 0.0]], 1.0)
    model = c1_jacobian_model()
    # A controller is refused at another period than the one it was designed for.
    with pytest.raises(ControlError, match="designed at"):
        simulate_closed_loop(C1(), model.controller(), SMALL_X0[:1], 0.1, 0.02)
    with pytest.raises(ControlError, match="dt = 0.02"):
        model.controller(poles=[0.9, 0.8], dt=0.02)


def test_on_blowup_mark_keeps_the_others() -> None:
    cubic = FunctionSystem(lambda x: x**3, lambda x: torch.ones_like(x), dim=2, name="cubic")
    x0 = [[10.0, 0.0], [0.0, 0.0], [0.0, 0.5]]
    result = simulate_closed_loop(cubic, lambda x: 0.0 * x[:, 0], x0, 1.0, 0.1, on_blowup="mark")
    assert np.array_equal(result.diverged, [True, False, False])
    assert np.isnan(result.x[0, 1:]).all() and np.isnan(result.u[0, 1:]).all()
    assert result.u[0, 0] == 0.0
    # The others are untouched by the blow-up: x2' = x2^3 from 0.5 is 0.5 / sqrt(1 - 0.5 t)
    # (RK4 at h = 0.01, error ~1e-9).
    exact = 0.5 / np.sqrt(1.0 - 0.5 * result.times)
    assert np.allclose(result.x[2, :, 1], exact, rtol=1e-7, atol=0)
    assert np.array_equal(result.x[1], np.zeros((11, 2)))
    t = convergence_time(result, (0.0, 0.0), 0.1)
    assert t[0] == np.inf and t[1] == 0.0 and t[2] == np.inf
    with pytest.raises(FlinnError, match="on_blowup"):
        simulate_closed_loop(cubic, lambda x: x[:, 0], x0, 1.0, 0.1, on_blowup="ignore")


# -- convergence_time ----------------------------------------------------------------------


def test_convergence_time_hand_made() -> None:
    times = np.arange(6.0)
    x = (
        np.array(
            [
                [5.0, 3.0, 0.5, 2.0, 0.5, 0.1],  # leaves the ball at t = 3, back for good at t = 4
                [0.1, 0.2, -0.3, 0.0, 0.9, 0.5],  # inside throughout
                [0.1, 0.2, 0.3, 0.0, 0.5, 5.0],  # outside at the end: never settled
                [np.nan, 2.0, 1.0, 1.0, 1.0, 1.0],  # NaN and 2 are outside; the boundary is inside
            ]
        )[:, :, None]
        + 2.0
    )  # around x_eq = 2
    result = ClosedLoopResult(times=times, x=x, u=np.zeros(x.shape[:2]))
    t = convergence_time(result, [2.0], 1.0)
    assert np.array_equal(t, [4.0, 0.0, np.inf, 2.0])


def test_convergence_time_norms() -> None:
    x = np.array([[[3.0, 3.0], [0.8, 0.8], [0.8, 0.8]]])  # (1, 3, 2)
    result = ClosedLoopResult(times=np.array([0.0, 0.5, 1.0]), x=x, u=np.zeros((1, 3)))
    assert convergence_time(result, (0.0, 0.0), 1.0, norm="inf")[0] == 0.5
    assert convergence_time(result, (0.0, 0.0), 1.0, norm="2")[0] == np.inf  # |.|_2 = 1.13
    with pytest.raises(FlinnError, match="norm"):
        convergence_time(result, (0.0, 0.0), 1.0, norm="max")
    with pytest.raises(FlinnError, match="radius"):
        convergence_time(result, (0.0, 0.0), 0.0)
    with pytest.raises(FlinnError, match="x_eq"):
        convergence_time(result, (0.0,), 1.0)


# -- the study and its figure --------------------------------------------------------------


@pytest.fixture(scope="module")
def study():  # noqa: ANN201
    model = c1_jacobian_model()
    poles = poles_from_continuous([-6.0, -8.0], DT)
    return closed_loop_study(model, C1(), (0.0, 0.0), poles, SMALL_X0, 6.0, 0.05, substeps=4)


def test_study_converges_faster_with_k(study) -> None:  # noqa: ANN001
    assert np.allclose(np.sort(study.poles), np.exp(np.array([-8.0, -6.0]) * DT), atol=1e-12)
    assert np.allclose(np.sort(study.model_poles), np.exp(np.array([-2.0, -1.0]) * DT), atol=1e-9)
    assert study.K.shape == (1, 2)
    assert np.isfinite(study.convergence_after).all()
    # Slowest rates 1 /s (v = 0) and 6 /s (K) from |x| ~ 0.5-0.7 to 0.05: 2-3.3 s and
    # 0.7-0.9 s here (ratios 0.27-0.39); K must at least halve every settling time.
    assert (study.convergence_after < 0.5 * study.convergence_before).all()
    assert study.before.x.shape == study.after.x.shape == (5, 601, 2)


def test_plot_closed_loop(study, tmp_path) -> None:  # noqa: ANN001
    files = plot_closed_loop(study, ("x1", "x2"), tmp_path / "c1_closed_loop")
    assert [f.suffix for f in files] == [".png", ".pdf"]
    assert all(f.exists() and f.stat().st_size > 1000 for f in files)
    # A v = 0 run that diverges (NaN from then on) still plots.
    nan_x = study.before.x.copy()
    nan_x[0, 300:] = np.nan
    nan_x[0, 1:300] *= 1e6
    before = ClosedLoopResult(study.before.times, nan_x, study.before.u)
    bad = dataclasses.replace(study, before=before)
    files = plot_closed_loop(bad, ("x1", "x2"), tmp_path / "diverged", state_units=("m", "m/s"))
    assert all(f.exists() and f.stat().st_size > 1000 for f in files)
    with pytest.raises(FlinnError, match="state_names"):
        plot_closed_loop(study, ("x1",), tmp_path / "bad")


def test_dithered_closed_loop_data() -> None:
    from flinn.evaluation.closed_loop import dithered_closed_loop_data

    model = c1_jacobian_model()
    ctrl = model.controller(poles=poles_from_continuous([-3.0, -4.0], DT), u_limit=1.0)
    data = dithered_closed_loop_data(C1(), ctrl, SMALL_X0[:3], 0.5, dither_rms=0.3, seed=0)
    assert data.num_trajectories == 3 and data.dt == DT and data.is_dense
    u = np.stack([t.u for t in data])
    assert np.abs(u).max() <= 1.0 + 1e-12  # the dither is clipped with the controller
    # The dither makes the inputs differ from the controller's alone, reproducibly.
    again = dithered_closed_loop_data(C1(), ctrl, SMALL_X0[:3], 0.5, dither_rms=0.3, seed=0)
    assert np.array_equal(u, np.stack([t.u for t in again]))
    plain = simulate_closed_loop(C1(), ctrl, SMALL_X0[:3], 0.5)
    assert np.abs(u[:, :-1] - plain.u[:, :-1]).max() > 0.05
