"""Tests for the paper's analytic baseline: the true system and the model's chain, together;
for m inputs, the arm and mixed-chains linearizations by hand, the block chain on held and
continuous inputs, and the baseline on datasets."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from torch import Tensor

from flinn.analytic import (
    AnalyticLinearization,
    RelativeDegreeError,
    SingularDecouplingError,
)
from flinn.data import Dataset
from flinn.errors import ArgumentError, DataError, FlinnError
from flinn.evaluation.analytic_prediction import BaselinePrediction, baseline_predict
from flinn.evaluation.baseline import dataset_inputs_multi, evaluate_analytic
from flinn.generation import simulate_dataset, simulate_experiment
from flinn.simulate import Simulation, simulate
from flinn.systems import C1, C2, C3, ControlAffineSystem
from flinn.systems.multi_input import MixedChains, TwoLinkArm

F64 = torch.float64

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
    """The joint [x | z] RK4 the split one replaces: one ODE, v computed inside every stage,
    x reset to ``restart`` at every sample."""
    from flinn.simulate import rk4_step

    n = system.n
    interval = {"k": 0}

    def rhs(t: float, y: Tensor) -> Tensor:
        x, z = y[:, :n], y[:, n:]
        ut = u(t)
        v = lin.input_to_v(x + offsets[:, interval["k"]], ut)
        return torch.cat([system.dynamics(x, ut), z[:, 1:], v[:, None]], dim=1)

    y = torch.cat([torch.from_numpy(restart[:, 0]), lin.phi(x0 + offsets[:, 0])], dim=1)
    out = [y]
    for k in range(times.size - 1):
        interval["k"] = k
        y = y.clone()
        y[:, :n] = torch.from_numpy(restart[:, k])
        t0, h = float(times[k]), float(times[k + 1] - times[k]) / substeps
        for s in range(substeps):
            y = rk4_step(rhs, t0 + s * h, y, h)
        out.append(y)
    return torch.stack(out, dim=1)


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


# -- m inputs ---------------------------------------------------------------------------------


def _arm_acceleration(p: TwoLinkArm, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``q'' = M(q)^-1 (tau - C(q, q') q' - g(q) - F q')`` at one state, written out from
    Spong, Hutchinson and Vidyasagar, ch. 7 (the planar elbow manipulator)."""
    q1, q2, w1, w2 = x
    d11 = (
        p.m1 * p.lc1**2
        + p.m2 * (p.l1**2 + p.lc2**2 + 2 * p.l1 * p.lc2 * math.cos(q2))
        + p.inertia1
        + p.inertia2
    )
    d12 = p.m2 * (p.lc2**2 + p.l1 * p.lc2 * math.cos(q2)) + p.inertia2
    d22 = p.m2 * p.lc2**2 + p.inertia2
    h = -p.m2 * p.l1 * p.lc2 * math.sin(q2)
    coriolis = np.array([h * w2 * w1 + (h * w2 + h * w1) * w2, -h * w1 * w1])
    g2 = p.m2 * p.lc2 * p.gravity * math.cos(q1 + q2)
    g1 = (p.m1 * p.lc1 + p.m2 * p.l1) * p.gravity * math.cos(q1) + g2
    friction = np.array([p.b1 * w1, p.b2 * w2])
    mass = np.array([[d11, d12], [d12, d22]])
    return np.linalg.solve(mass, tau - coriolis - np.array([g1, g2]) - friction)


# -- the linearization ------------------------------------------------------------------------


@pytest.mark.parametrize("arm", [TwoLinkArm(), TwoLinkArm().uncertain()], ids=["true", "wrong"])
def test_arm_linearization_by_hand(arm: TwoLinkArm) -> None:
    # Outputs (q1, q2), relative degree (2, 2): z = (q1, q1', q2, q2') and v = q''.
    lin = AnalyticLinearization(arm)
    x = _states(arm, 12, 0)
    u = torch.from_numpy(np.random.default_rng(1).normal(0.0, 5.0, (12, 2)))
    assert lin.relative_degree == (2, 2)
    assert torch.equal(lin.phi(x), x[:, [0, 2, 1, 3]])
    _, jac = lin.phi_and_jacobian(x)
    assert torch.equal(jac, torch.eye(4, dtype=F64)[[0, 2, 1, 3]].expand(12, 4, 4))
    v = lin.input_to_v(x, u)
    for xi, ui, vi in zip(x.numpy(), u.numpy(), v.numpy(), strict=True):
        assert np.abs(vi - _arm_acceleration(arm, xi, ui)).max() < 1e-10
    assert torch.allclose(lin.v_to_input(x, v), u, rtol=1e-12, atol=1e-11)
    lin.check(x)


def test_mixed_linearization_by_hand() -> None:
    s = MixedChains()
    lin = AnalyticLinearization(s)
    x = _states(s, 20, 2)
    x1, x2, x3 = x.unbind(1)
    z = lin.phi(x)
    assert torch.equal(z[:, 0], x1) and torch.equal(z[:, 2], x3)
    assert torch.allclose(z[:, 1], x2 + s.d1 * x1**3 + s.d2 * torch.sin(x3), rtol=1e-14, atol=0)
    _, jac = lin.phi_and_jacobian(x)
    expected = torch.zeros(20, 3, 3, dtype=F64)
    expected[:, 0, 0] = expected[:, 2, 2] = expected[:, 1, 1] = 1.0
    expected[:, 1, 0] = 3 * s.d1 * x1**2
    expected[:, 1, 2] = s.d2 * torch.cos(x3)
    assert torch.allclose(jac, expected, rtol=1e-14, atol=1e-15)
    u = torch.randn(20, 2, generator=torch.Generator().manual_seed(3), dtype=F64)
    # v = (d/dt of z_2, d/dt of x3) along x' = f + G u: the chain rule by hand.
    dx = s.dynamics(x, u)
    v = lin.input_to_v(x, u)
    assert torch.allclose(v[:, 0], (expected[:, 1] * dx).sum(dim=1), rtol=1e-12, atol=1e-12)
    assert torch.allclose(v[:, 1], dx[:, 2], rtol=1e-14, atol=1e-14)
    assert torch.allclose(lin.v_to_input(x, v), u, rtol=1e-11, atol=1e-12)


@dataclass(frozen=True)
class _Pair(ControlAffineSystem):
    """``x' = -x + G u`` with ``G = [[1, c], [c, 1]]``: singular decoupling where ``c = 1``."""

    c: float = 0.5

    state_names = ("x1", "x2")
    state_units = ("", "")
    input_names = ("u1", "u2")
    input_units = ("", "")
    initial_box = ((-1.0, -1.0), (1.0, 1.0))
    input_box = ((-1.0, -1.0), (1.0, 1.0))
    output_states = (0, 1)
    indices = (1, 1)

    def f(self, x: Tensor) -> Tensor:
        return -x

    def G(self, x: Tensor) -> Tensor:
        g = torch.tensor([[1.0, self.c], [self.c, 1.0]], dtype=x.dtype)
        return g.expand(x.shape[0], 2, 2)

    def uncertain(self) -> _Pair:
        return _Pair(c=1.0)


def test_linearization_refuses_what_it_cannot_do() -> None:
    arm = TwoLinkArm()
    with pytest.raises(ArgumentError, match=r"sums to 3, not n = 4"):
        AnalyticLinearization(arm, relative_degree=(2, 1))
    with pytest.raises(ArgumentError, match="give relative_degree with explicit outputs"):
        AnalyticLinearization(arm, outputs=[lambda x: x[:, 0], lambda x: x[:, 1]])
    with pytest.raises(ArgumentError, match="1 outputs for 2 inputs"):
        AnalyticLinearization(arm, outputs=[lambda x: x[:, 0]], relative_degree=(4,))
    wrong_degree = AnalyticLinearization(arm, relative_degree=(1, 3))
    with pytest.raises(RelativeDegreeError, match=r"relative degree \(2, 2\) .* not \(1, 3\)"):
        wrong_degree.check(_states(arm, 5, 0))
    singular = AnalyticLinearization(_Pair(c=1.0))
    x = _states(_Pair(), 4, 0)
    with pytest.raises(SingularDecouplingError, match="singular at 4 of 4"):
        singular.check(x)
    with pytest.raises(SingularDecouplingError, match="singular at 4 of 4 states"):
        singular.v_to_input(x, torch.zeros(4, 2, dtype=F64))


# -- the baseline on trajectories -------------------------------------------------------------


@pytest.mark.parametrize("system", [TwoLinkArm(), MixedChains()], ids=["arm", "mixed"])
def test_the_exact_model_predicts_the_true_trajectories(system: ControlAffineSystem) -> None:
    sim = _experiment(system, trajectories=3, duration=0.3, rate=100.0, seed=4)
    x0 = torch.from_numpy(sim.x[:, 0].copy())
    lin = AnalyticLinearization(system)
    for method in ("rk4", "adaptive"):
        pred = baseline_predict(system, lin, x0, sim.u, sim.times, method=method)
        assert pred.method == method and pred.unconverged == 0
        assert pred.x_hat.shape == pred.x_true.shape == pred.z.shape == sim.x.shape
        # The true system is re-integrated with the same held inputs (simulate's RK4 at
        # 10 substeps against 20 here, or DOP853), and x_hat follows it through phi^-1.
        assert np.abs(pred.x_true - sim.x).max() < 1e-8
        assert pred.error.max() < 1e-8
    wrong = AnalyticLinearization(system.uncertain())
    pred = baseline_predict(system, wrong, x0, sim.u, sim.times)
    assert pred.method == "rk4"  # held inputs: auto takes the fixed step
    assert pred.error[:, 1:].min(axis=0).max() > 1e-4
    # The wrong model's error grows with the horizon, on average.
    assert pred.error[:, -1].mean() > 4 * pred.error[:, 5].mean()


def test_the_wrong_arm_chain_integrates_the_wrong_accelerations() -> None:
    # z = (q1, q1', q2, q2') of the wrong model, driven by v = q''_wrong at the true state: over
    # each sample interval, z's velocities change by the wrong model's acceleration at the
    # interval's midpoint state (midpoint rule, O(dt^3) per interval), written out by hand.
    arm, wrong = TwoLinkArm(), TwoLinkArm().uncertain()
    sim = _experiment(arm, trajectories=2, duration=0.1, rate=400.0, seed=5)
    x0 = torch.from_numpy(sim.x[:, 0].copy())
    pred = baseline_predict(arm, AnalyticLinearization(wrong), x0, sim.u, sim.times)
    dt = sim.dt
    for i in range(2):
        for k in range(sim.times.size - 1):
            mid = 0.5 * (pred.x_true[i, k] + pred.x_true[i, k + 1])
            acc = _arm_acceleration(wrong, mid, sim.u[i, k])
            dz = (pred.z[i, k + 1, [1, 3]] - pred.z[i, k, [1, 3]]) / dt
            assert np.abs(dz - acc).max() < 1e-3 * (1.0 + np.abs(acc).max())
    # And the wrong model is not the true one: those accelerations differ.
    x = sim.x[0, 10]
    assert (
        np.abs(
            _arm_acceleration(wrong, x, sim.u[0, 10]) - _arm_acceleration(arm, x, sim.u[0, 10])
        ).max()
        > 1e-2
    )


def test_tip_outputs_map_back_through_newton() -> None:
    # Outputs: the tip of link 2 (length 1 m), relative degree (2, 2) away from q2 = 0, pi.
    # phi is nonlinear, so x_hat = phi^-1(z) is Newton's work: with the exact model it must
    # still give back the true states.
    arm = TwoLinkArm()

    def px(x: Tensor) -> Tensor:
        return arm.l1 * torch.cos(x[:, 0]) + torch.cos(x[:, 0] + x[:, 1])

    def py(x: Tensor) -> Tensor:
        return arm.l1 * torch.sin(x[:, 0]) + torch.sin(x[:, 0] + x[:, 1])

    lin = AnalyticLinearization(arm, outputs=(px, py), relative_degree=(2, 2))
    x0 = torch.tensor([[0.3, 1.2, 0.2, -0.3], [-1.0, -1.5, 0.0, 0.4]], dtype=F64)
    times = np.arange(21) * 0.005
    u = np.zeros((2, 21, 2))
    u[:, :, 0], u[:, :, 1] = 10.0, 2.0  # roughly holds the arm against gravity
    lin.check(x0)
    pred = baseline_predict(arm, lin, x0, u, times, method="rk4")
    assert pred.unconverged == 0
    assert np.abs(pred.x_hat - pred.x_true).max() < 1e-8
    assert np.abs(pred.x_true[:, -1] - pred.x_true[:, 0]).max() > 1e-2  # it did move


def test_a_continuous_input_is_evaluated_at_every_stage() -> None:
    system = MixedChains()
    sim = _experiment(system, trajectories=2, duration=0.3, rate=100.0, seed=6, hold="signal")
    x0 = torch.from_numpy(sim.x[:, 0].copy())
    lin = AnalyticLinearization(system)
    pred = baseline_predict(system, lin, x0, sim.signal, sim.times)
    assert pred.method == "adaptive"  # smooth system and model, continuous input
    assert np.abs(pred.x_true - sim.x).max() < 1e-8 and pred.error.max() < 1e-8
    # The same samples held instead: another input, other trajectories.
    held = baseline_predict(system, lin, x0, sim.u, sim.times)
    assert np.abs(held.x_true - sim.x).max() > 1e-4


def test_baseline_predict_rejects_bad_m_input_arguments() -> None:
    arm = TwoLinkArm()
    lin = AnalyticLinearization(arm)
    x0 = _states(arm, 2, 0)
    times = np.arange(3) * 0.01
    u = np.zeros((2, 3, 2))
    with pytest.raises(ArgumentError, match=r"inputs must have shape \(N, K, m\) = \(2, 3, 2\)"):
        baseline_predict(arm, lin, x0, np.zeros((2, 3)), times)
    with pytest.raises(ArgumentError, match=r"u_fn\(t\) must return shape \(2, 2\)"):
        baseline_predict(arm, lin, x0, lambda t: torch.zeros(2), times, method="rk4")
    with pytest.raises(ArgumentError, match="linearization has"):
        baseline_predict(MixedChains(), lin, x0[:, :3], u, times)
    with pytest.raises(ArgumentError, match="method must be one of"):
        baseline_predict(arm, lin, x0, u, times, method="euler")
    with pytest.raises(ArgumentError, match="strictly increasing"):
        baseline_predict(arm, lin, x0, u, times[::-1].copy())


# -- on a dataset -----------------------------------------------------------------------------


def test_evaluate_analytic_on_arm_data() -> None:
    arm = TwoLinkArm()
    data = simulate_dataset(arm, trajectories=3, duration=0.2, rate=100.0, seed=7)
    exact = evaluate_analytic(data, arm, model_system=arm, horizons=(0.1, 0.2))
    wrong = evaluate_analytic(data, arm, horizons=(0.1, 0.2), batch_size=2)
    assert exact.model == "exact" and wrong.model == "uncertain"
    assert exact.input_source == wrong.input_source == "held samples"
    assert exact.stats.mean_abs_error.shape == (2, 4)
    assert exact.stats.mean_abs_error.max() < 1e-8 and exact.resimulation_error < 1e-8
    assert wrong.resimulation_error < 1e-8  # the same true system, re-integrated
    assert (wrong.stats.mean_abs_error > 1e3 * exact.stats.mean_abs_error + 1e-6).all()
    assert (wrong.stats.mean_abs_error[1] > wrong.stats.mean_abs_error[0]).all()
    block = wrong.to_json()
    assert set(block) == {
        "mean_abs_error",
        "std_abs_error",
        "trajectories",
        "model",
        "input_source",
        "unconverged_samples",
    }
    assert block["trajectories"] == 3 and block["unconverged_samples"] == 0


def test_evaluate_analytic_uses_a_rebuilt_excitation() -> None:
    system = MixedChains()
    sim = _experiment(system, trajectories=2, duration=0.2, rate=100.0, seed=8, hold="signal")
    meta = {"generator": {"hold": "signal"}, "excitation": sim.signal.to_metadata()}
    data = Dataset(sim.x, sim.u, sim.dt, system.name, system.state_names, metadata=meta)
    signal, source = dataset_inputs_multi(data, 2)
    assert source == "excitation" and callable(signal)
    result = evaluate_analytic(data, system, model_system=system, horizons=(0.1, 0.2))
    assert result.input_source == "excitation" and result.stats.mean_abs_error.max() < 1e-8
    # Samples that the excitation does not reproduce: held samples instead.
    edited = Dataset(sim.x, sim.u + 0.1, sim.dt, system.name, system.state_names, metadata=meta)
    assert dataset_inputs_multi(edited, 2)[1] == "held samples"


def test_evaluate_analytic_refuses_a_singular_model_in_one_line() -> None:
    system = _Pair()
    sim = simulate(system, _states(system, 2, 0), np.zeros((2, 11, 2)), 0.01)
    data = Dataset(sim.x, sim.u, sim.dt, None, system.state_names)
    with pytest.raises(SingularDecouplingError) as info:
        evaluate_analytic(data, system, horizons=(0.1,))
    assert isinstance(info.value, FlinnError) and "\n" not in str(info.value)
    assert "decoupling matrix is singular at 22 of 22 sampled states" in str(info.value)
    # The true model is regular: the baseline runs.
    assert evaluate_analytic(data, system, system, horizons=(0.1,)).stats.count == 2


def test_evaluate_analytic_checks_the_input_count() -> None:
    arm = TwoLinkArm()
    data = simulate_dataset(arm, trajectories=2, duration=0.05, seed=0)
    one_input = Dataset(data.x, data.u[:, :, 0], data.dt, data.system, data.state_names)
    with pytest.raises(DataError, match="dataset has 1 inputs but system 'two-link-arm' has 2"):
        evaluate_analytic(one_input, arm)


def _experiment(system: ControlAffineSystem, *args: object, **kwargs: object) -> Simulation:
    """The simulation of :func:`simulate_experiment` (the former ``simulate_multi_experiment``)."""
    return simulate_experiment(system, *args, **kwargs).simulation  # type: ignore[arg-type]
