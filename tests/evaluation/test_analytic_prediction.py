"""Tests for the paper's analytic baseline: the true system and the model's chain, together."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import Tensor

from flinn.analytic import AnalyticLinearization
from flinn.errors import FlinnError
from flinn.evaluation.analytic_prediction import BaselinePrediction, baseline_predict
from flinn.systems import C1, C2, C3, ControlAffineSystem

torch.set_num_threads(1)


def _states(system: ControlAffineSystem, count: int, seed: int) -> Tensor:
    return system.sample_initial_states(count, torch.Generator().manual_seed(seed))


def _multisine(count: int, seed: int, amplitude: float = 1.0):
    """u_i(t) = sum_j M_ij sin(w_ij t + p_ij), the paper's law for M, w, p; smooth, (count,)."""
    rng = np.random.default_rng(seed)
    m = torch.from_numpy(amplitude * rng.normal(1.0, 1.0, (count, 3)))
    w = torch.from_numpy(rng.uniform(0.5, 1.5, (count, 3)))
    p = torch.from_numpy(rng.uniform(-math.pi, math.pi, (count, 3)))
    return lambda t: (m * torch.sin(w * t + p)).sum(dim=1)


# -- the paper's baseline ---------------------------------------------------------------------


def _mean_error_at(pred: BaselinePrediction, t: float) -> float:
    k = int(np.argmin(np.abs(pred.times - t)))
    return float(pred.error[:, k].mean())


@pytest.mark.parametrize("system", [C1(), C2()], ids=["c1", "c2"])
def test_baseline_exact_and_uncertain_smooth(system: ControlAffineSystem) -> None:
    x0 = _states(system, 3, seed=13)
    u = _multisine(3, seed=14)
    times = np.linspace(0.0, 2.0, 201)
    exact = baseline_predict(system, AnalyticLinearization(system), x0, u, times)
    wrong = baseline_predict(system, AnalyticLinearization(system.uncertain()), x0, u, times)
    assert exact.method == wrong.method == "adaptive"
    assert exact.x_hat.shape == exact.x_true.shape == exact.z.shape == (3, 201, system.n)
    assert np.allclose(exact.x_hat[:, 0], x0.numpy(), atol=1e-12, rtol=0)
    exact_max = float(exact.error.max())
    w05, w2 = _mean_error_at(wrong, 0.5), _mean_error_at(wrong, 2.0)
    print(
        f"\n{system.name} adaptive: exact-model max |x_hat - x| = {exact_max:.2e}; "
        f"uncertain-model mean |x_hat - x| at 0.5 s = {w05:.3g}, at 2 s = {w2:.3g}, "
        f"per state at 2 s = {np.round(wrong.error[:, -1].mean(axis=0), 3).tolist()}"
    )
    assert exact_max < 1e-5
    assert w2 > 100 * exact_max
    assert w2 > w05
    # both runs integrate the same true system
    assert np.allclose(exact.x_true, wrong.x_true, rtol=1e-7, atol=1e-7)


def test_baseline_c3_fixed_step() -> None:
    system = C3()
    x0 = _states(system, 3, seed=15)
    u = _multisine(3, seed=16)
    times = np.linspace(0.0, 2.0, 101)
    # "auto" picks fixed-step RK4 for C3: sgn(x4) makes adaptive steps collapse at sticking.
    exact = baseline_predict(system, AnalyticLinearization(system), x0, u, times, substeps=10)
    wrong = baseline_predict(
        system, AnalyticLinearization(system.uncertain()), x0, u, times, substeps=10
    )
    assert exact.method == wrong.method == "rk4"
    e05, e2 = _mean_error_at(exact, 0.5), _mean_error_at(exact, 2.0)
    w05, w2 = _mean_error_at(wrong, 0.5), _mean_error_at(wrong, 2.0)
    print(
        f"\nc3 rk4 (h = 2 ms): exact-model mean |x_hat - x| at 0.5 s = {e05:.3g}, at 2 s = "
        f"{e2:.3g}, max = {exact.error.max():.3g}; uncertain-model at 0.5 s = {w05:.3g}, "
        f"at 2 s = {w2:.3g}, per state at 2 s = "
        f"{np.round(wrong.error[:, -1].mean(axis=0), 3).tolist()}"
    )
    # Not 1e-5 with the exact model: the spring's k2 sgn(d) d^2 term makes k'(d) = k1 +
    # 2 k2 |d| + 3 k3 d^2 kinked, so L_f^3 h has a gradient jump and v = L_f^4 h + ... jumps
    # at every sign change of d = x1 - x3 (as it does at every sign change of x4 through the
    # friction). A fixed step straddling a jump integrates x and z inconsistently, an O(h)
    # error per crossing that the chain z1' = z2, ..., z4' = v then carries open-loop.
    # Measured with these seeds, mean |x_hat - x| at 0.5 s / 2 s: 0.22 / 2.3 at h = 2 ms,
    # 0.092 / 1.6 at 1 ms, 0.042 / 0.70 at 0.5 ms (first order in h); the bounds below keep
    # a 4x margin. DOP853 (rtol 1e-10) on one trajectory gets 4e-5, see the slow test below.
    assert e05 < 1.0
    assert e2 < 10.0
    assert w2 > 10 * e2
    assert w2 > w05


@pytest.mark.slow
def test_c3_fixed_step_against_adaptive_on_one_trajectory() -> None:
    # The paper's grid (200 Hz, 2 s) and the default substeps = 20 (h = 0.25 ms).
    system = C3()
    x0 = _states(system, 1, seed=30)
    u = _multisine(1, seed=31)
    times = np.linspace(0.0, 2.0, 401)
    for model in (system, system.uncertain()):
        lin = AnalyticLinearization(model)
        adaptive = baseline_predict(system, lin, x0, u, times, method="adaptive")
        rk4 = baseline_predict(system, lin, x0, u, times, method="rk4")
        dx = np.abs(rk4.x_true - adaptive.x_true).max(axis=(0, 1))
        dxhat = np.abs(rk4.x_hat - adaptive.x_hat).max(axis=(0, 1))
        print(
            f"\nc3 {'exact' if model == system else 'uncertain'} model, rk4 - adaptive: max "
            f"|x_true diff| = {np.round(dx, 6).tolist()}, max |x_hat diff| = "
            f"{np.round(dxhat, 3).tolist()}; |x_hat - x| at 2 s adaptive = "
            f"{np.round(adaptive.error[0, -1], 6).tolist()}, rk4 = "
            f"{np.round(rk4.error[0, -1], 3).tolist()}"
        )
        assert dx.max() < 1e-2  # the true system alone is integrated consistently
        if model == system:
            assert adaptive.error.max() < 1e-3


def test_auto_picks_the_integrator_by_smoothness() -> None:
    times = np.array([0.0, 0.01])
    for system, expected in ((C1(), "adaptive"), (C3(), "rk4"), (C3().uncertain(), "rk4")):
        x0 = _states(system, 2, seed=17)
        pred = baseline_predict(
            system, AnalyticLinearization(system), x0, _multisine(2, 18), times, substeps=2
        )
        assert pred.method == expected
        assert pred.z.shape == (2, 2, system.n)


def test_rk4_converges_to_adaptive_at_fourth_order() -> None:
    system = C2()
    x0 = _states(system, 2, seed=19)
    u = _multisine(2, seed=20)
    times = np.linspace(0.0, 0.5, 26)
    lin = AnalyticLinearization(system.uncertain())
    ref = baseline_predict(system, lin, x0, u, times, method="adaptive")
    errors = []
    for substeps in (4, 8):  # h = 5 ms, 2.5 ms
        rk4 = baseline_predict(system, lin, x0, u, times, method="rk4", substeps=substeps)
        assert rk4.method == "rk4"
        errors.append(np.abs(rk4.x_true - ref.x_true).max() + np.abs(rk4.z - ref.z).max())
    print(f"\nc2 rk4 vs adaptive, h = 5 ms / 2.5 ms: {errors[0]:.2e} / {errors[1]:.2e}")
    assert errors[1] < 1e-5
    assert errors[0] / errors[1] > 10.0  # 2^4 = 16 for a fourth-order method


def test_restart_resets_the_true_state() -> None:
    system = C1()
    x0 = _states(system, 2, seed=21)
    u = _multisine(2, seed=22)
    times = np.linspace(0.0, 0.5, 26)
    lin = AnalyticLinearization(system.uncertain())
    plain = baseline_predict(system, lin, x0, u, times, method="rk4", substeps=10)
    # restarting on the states it would reach anyway changes nothing
    same = baseline_predict(
        system, lin, x0, u, times, method="rk4", substeps=10, restart=plain.x_true
    )
    assert np.abs(same.x_hat - plain.x_hat).max() < 1e-9
    # kicked states (process noise): x_true is the record, and v follows the kicked truth
    kicks = np.random.default_rng(23).normal(0.0, 0.1, plain.x_true.shape)
    kicks[:, 0] = 0.0
    kicked = plain.x_true + kicks
    for method in ("rk4", "adaptive"):
        pred = baseline_predict(
            system, lin, x0, u, times, method=method, substeps=10, restart=kicked
        )
        assert np.array_equal(pred.x_true, kicked)
        assert np.abs(pred.x_hat - plain.x_hat).max() > 1e-3
    with pytest.raises(FlinnError, match="restart must have shape"):
        baseline_predict(system, lin, x0, u, times, restart=kicked[:, :-1])


def test_baseline_rejects_bad_arguments() -> None:
    system = C1()
    lin = AnalyticLinearization(system)
    x0 = _states(system, 2, seed=24)
    u = _multisine(2, seed=25)
    times = np.linspace(0.0, 0.1, 3)
    with pytest.raises(FlinnError, match="method must be one of"):
        baseline_predict(system, lin, x0, u, times, method="euler")
    with pytest.raises(FlinnError, match="strictly increasing"):
        baseline_predict(system, lin, x0, u, times[::-1])
    with pytest.raises(FlinnError, match="u_fn"):
        baseline_predict(system, lin, x0, lambda t: torch.zeros(3), times)
    with pytest.raises(FlinnError, match="linearization has n = 3"):
        baseline_predict(system, AnalyticLinearization(C2()), x0, u, times)


# -- the fast paths: split RK4 and blocked Newton -----------------------------------------------


def _joint_rk4(system, lin, x0, u, times, substeps, restart, offsets):
    """The joint [x | z] RK4 the split one replaces: one ODE, v computed inside every stage."""
    from flinn.evaluation.analytic_prediction import _integrate

    n = system.n
    interval = {"k": 0}

    def rhs(t: float, y: Tensor) -> Tensor:
        x, z = y[:, :n], y[:, n:]
        ut = u(t)
        v = lin.input_to_v(x + offsets[:, interval["k"]], ut)
        return torch.cat([system.dynamics(x, ut), z[:, 1:], v[:, None]], dim=1)

    y0 = torch.cat([torch.from_numpy(restart[:, 0]), lin.phi(x0 + offsets[:, 0])], dim=1)
    return _integrate(
        rhs, y0, times, "rk4", 0, 0, substeps, restart, True, lambda k: interval.update(k=k)
    )


def test_split_rk4_is_the_joint_rk4() -> None:
    system = C3()
    x0 = _states(system, 2, seed=40)
    u = _multisine(2, seed=41)
    times = np.linspace(0.0, 0.1, 11)
    lin = AnalyticLinearization(system.uncertain())
    rng = np.random.default_rng(42)
    restart = baseline_predict(system, lin, x0, u, times, substeps=4).x_true
    restart = restart + rng.normal(0.0, 1e-2, restart.shape) * (np.arange(11) > 0)[:, None]
    offsets = rng.normal(0.0, 1e-3, restart.shape)
    split = baseline_predict(
        system,
        lin,
        x0,
        u,
        times,
        method="rk4",
        substeps=4,
        restart=restart,
        measurement_offsets=offsets,
    )
    joint = _joint_rk4(system, lin, x0, u, times, 4, restart, torch.from_numpy(offsets))
    # The same arithmetic, part by part: equal to the last bit (asserted at 1e-13).
    np.testing.assert_allclose(split.z, joint[:, :, 4:].numpy(), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(split.x_true, restart)


def test_blocked_newton_equals_one_sample_at_a_time() -> None:
    system = C3()
    x0 = _states(system, 2, seed=43)
    u = _multisine(2, seed=44)
    times = np.linspace(0.0, 0.2, 41)
    for max_iter in (50, 2):  # 2: the blocks' far guesses fail and are solved again
        lin = AnalyticLinearization(system.uncertain(), newton_max_iter=max_iter)
        preds = [
            baseline_predict(system, lin, x0, u, times, substeps=2, newton_block=block)
            for block in (1, 16)
        ]
        for pred in preds[1:]:
            assert pred.unconverged == preds[0].unconverged
            scale = float(np.abs(preds[0].x_hat).max())
            assert float(np.abs(pred.x_hat - preds[0].x_hat).max()) <= 1e-10 * scale
    assert preds[0].unconverged > 0
    with pytest.raises(FlinnError, match="newton_block"):
        baseline_predict(system, lin, x0, u, times, newton_block=0)
