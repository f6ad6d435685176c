"""Tests for the analytic feedback linearization: Lie derivatives, phi^{-1}, the chain; for m
inputs, vector relative degree and decoupling matrix against hand-derived references: the
two-link arm (M(q)^-1, and J(q) M(q)^-1 for the end-effector with its singularity), the
mixed-chains system, and one input as the single chain of C1."""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
import pytest
import torch
from torch import Tensor

from flinn.analytic import (
    AnalyticLinearization,
    Decoupling,
    RelativeDegreeError,
    SingularDecouplingError,
    brunovsky,
    check_decoupling,
    decoupling,
    decoupling_matrix,
    default_outputs,
    input_gain_rows,
    input_gains,
    lie_derivatives,
    vector_relative_degree,
)
from flinn.errors import ArgumentError, FlinnError
from flinn.systems import C1, C2, C3, ControlAffineSystem, FunctionSystem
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


# -- hand-derived Lie derivatives (output h = x1) ---------------------------------------------


def _hand_c1(s: C1, x: Tensor) -> tuple[list[Tensor], list[Tensor]]:
    x1, x2 = x[:, 0], x[:, 1]
    l1 = x2 + s.d1 * x1**3 + s.d2 * x1
    l2 = (3 * s.d1 * x1**2 + s.d2) * l1 + s.d3 * x1 * torch.sin(x2)
    # g = e2: L_g h = dh/dx2 = 0, L_g L_f h = d(L_f h)/dx2 = 1
    return [x1, l1, l2], [torch.zeros_like(x1), torch.ones_like(x1)]


def _hand_c2(s: C2, x: Tensor) -> tuple[list[Tensor], list[Tensor]]:
    x1, x2, x3 = x[:, 0], x[:, 1], x[:, 2]
    f1 = s.d1 * x2 + torch.sin(x1)
    f2 = s.d2 * x3 + s.d3 * torch.sin(x1) * torch.cos(x2)
    f3 = -x1 * x2 * torch.cos(x3)
    l1 = f1
    l2 = torch.cos(x1) * f1 + s.d1 * f2  # grad(L_f h) = (cos x1, d1, 0)
    # grad(L_f^2 h), term by term from l2 = cos(x1) f1 + d1 f2:
    dl2_dx1 = -torch.sin(x1) * f1 + torch.cos(x1) ** 2 + s.d1 * s.d3 * torch.cos(x1) * torch.cos(x2)
    dl2_dx2 = s.d1 * torch.cos(x1) - s.d1 * s.d3 * torch.sin(x1) * torch.sin(x2)
    dl2_dx3 = s.d1 * s.d2
    l3 = dl2_dx1 * f1 + dl2_dx2 * f2 + dl2_dx3 * f3
    zero = torch.zeros_like(x1)
    # g = e3: only d/dx3 survives; L_f h and h do not depend on x3
    return [x1, l1, l2, l3], [zero, zero, zero + s.d1 * s.d2]


def _hand_c3(s: C3, x: Tensor) -> tuple[list[Tensor], list[Tensor]]:
    x1, x2, x3, x4 = x.unbind(dim=1)
    c = s.mass * s.gravity * s.length / s.inertia_link
    i, j = s.inertia_link, s.inertia_motor
    d = x1 - x3
    spring = s.k1 * d + s.k2 * torch.sign(d) * d**2 + s.k3 * d**3
    dspring = s.k1 + 2 * s.k2 * d.abs() + 3 * s.k3 * d**2  # k'(d)
    ddspring = 2 * s.k2 * torch.sign(d) + 6 * s.k3 * d  # k''(d), away from d = 0
    friction = (
        s.f_v * x4 + s.f_c * torch.sign(x4) + (s.f_s - s.f_v) * torch.exp(-((x4 / s.w_s) ** 2))
    )
    f2 = -c * torch.sin(x1) - spring / i
    f4 = (spring - friction) / j
    l1 = x2
    l2 = f2
    # d/dt of l2 along f: (-c cos x1 - k'/I) x2 + (k'/I) x4
    l3 = -c * torch.cos(x1) * x2 - dspring * (x2 - x4) / i
    # grad l3 = (c sin x1 x2 - k''(x2 - x4)/I, -c cos x1 - k'/I, k''(x2 - x4)/I, k'/I),
    # dotted with f = (x2, f2, x4, f4); the two k'' terms combine into -k''(x2 - x4)^2 / I.
    l4 = (
        c * torch.sin(x1) * x2**2
        - ddspring * (x2 - x4) ** 2 / i
        - (c * torch.cos(x1) + dspring / i) * f2
        + dspring * f4 / i
    )
    zero = torch.zeros_like(x1)
    # g = e4 / J: only d/dx4 survives, and only l3 depends on x4 (through k'(x2 - x4)/I)
    return [x1, l1, l2, l3, l4], [zero, zero, zero, dspring / (i * j)]


HAND = {"c1": (C1(), _hand_c1), "c2": (C2(), _hand_c2), "c3": (C3(), _hand_c3)}


@pytest.mark.parametrize("name", sorted(HAND))
@pytest.mark.parametrize("uncertain", [False, True])
def test_lie_derivatives_match_hand_derivations(name: str, uncertain: bool) -> None:
    system, hand = HAND[name]
    if uncertain:
        system = system.uncertain()
    x = _states(system, 64, seed=1)
    values, gains = hand(system, x)
    auto = lie_derivatives(system, x, order=system.n)
    assert len(auto) == system.n + 1
    for k, (a, b) in enumerate(zip(auto, values, strict=True)):
        assert a.shape == (64,) and a.dtype == torch.float64
        scale = 1.0 + b.abs()
        assert float(((a - b).abs() / scale).max()) < 1e-8, f"L_f^{k} h"
    auto_gains = input_gains(system, x)
    assert len(auto_gains) == system.n
    for k, (a, b) in enumerate(zip(auto_gains, gains, strict=True)):
        assert float(((a - b).abs() / (1.0 + b.abs())).max()) < 1e-8, f"L_g L_f^{k} h"


def test_lie_derivatives_through_sign_and_exp() -> None:
    # f = (x2 + exp(-x1), -sgn(x2) x1), g = e2, h = x1; sgn contributes a zero derivative.
    def f(x: Tensor) -> Tensor:
        return torch.stack([x[:, 1] + torch.exp(-x[:, 0]), -torch.sign(x[:, 1]) * x[:, 0]], 1)

    def g(x: Tensor) -> Tensor:
        return torch.stack([torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])], 1)

    system = FunctionSystem(f, g, dim=2)
    x = torch.randn(32, 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    x1, x2 = x[:, 0], x[:, 1]
    e = torch.exp(-x1)
    f1, f2 = x2 + e, -torch.sign(x2) * x1
    l1 = f1
    l2 = -e * f1 + f2  # grad l1 = (-e, 1)
    l3 = (e * f1 + e**2 - torch.sign(x2)) * f1 - e * f2  # grad l2 = (e f1 + e^2 - sgn x2, -e)
    auto = lie_derivatives(system, x, order=3)
    for a, b in zip(auto, [x1, l1, l2, l3], strict=True):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-10)
    gains = input_gains(system, x, order=2)
    for a, b in zip(gains, [torch.zeros_like(x1), torch.ones_like(x1), -e], strict=True):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-12)


def test_lie_derivatives_custom_output_and_no_grad() -> None:
    system = C1()
    x = _states(system, 8, seed=4)
    with torch.no_grad():  # the library turns gradients on internally
        h, l1 = lie_derivatives(system, x, order=1, output=lambda x: x[:, 1])
    assert torch.allclose(h, x[:, 1], atol=0.0)
    assert torch.allclose(l1, system.d3 * x[:, 0] * torch.sin(x[:, 1]), rtol=1e-12, atol=1e-12)
    with pytest.raises(FlinnError, match="output h must map"):
        lie_derivatives(system, x, order=1, output=lambda x: x)
    with pytest.raises(FlinnError, match=r"shape \(batch, 2\)"):
        lie_derivatives(system, torch.zeros(3, 3, dtype=torch.float64), order=1)


# -- linearization ----------------------------------------------------------------------------


@pytest.mark.parametrize("system", [C1(), C2(), C3(), C1().uncertain(), C3().uncertain()])
def test_relative_degree_check_passes(system: ControlAffineSystem) -> None:
    AnalyticLinearization(system).check_relative_degree(_states(system, 200, seed=5))


def _chain_system(g_first: bool = False, g_scale_x1: bool = False) -> FunctionSystem:
    def f(x: Tensor) -> Tensor:
        return torch.stack([x[:, 1], torch.zeros_like(x[:, 0])], 1)

    def g(x: Tensor) -> Tensor:
        one, zero = torch.ones_like(x[:, 0]), torch.zeros_like(x[:, 0])
        if g_first:
            return torch.stack([one, zero], 1)
        return torch.stack([zero, x[:, 0] if g_scale_x1 else one], 1)

    return FunctionSystem(f, g, dim=2)


def test_relative_degree_check_fails_clearly() -> None:
    x = torch.randn(50, 2, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    AnalyticLinearization(_chain_system()).check_relative_degree(x)  # the double integrator
    # input enters the first state: relative degree 1 with h = x1
    with pytest.raises(
        FlinnError, match=r"relative degree \(1,\) on the sampled states, not \(2,\)"
    ):
        AnalyticLinearization(_chain_system(g_first=True)).check_relative_degree(x)
    # wrong output for C1: h = x2 has relative degree 1
    c1 = C1()
    with pytest.raises(FlinnError, match=r"relative degree \(1,\) .*not \(2,\)"):
        AnalyticLinearization(c1, output=lambda x: x[:, 1]).check_relative_degree(
            _states(c1, 20, seed=7)
        )
    # g = (0, x1): L_g L_f h = x1 vanishes at the sampled states with x1 = 0
    x[:3, 0] = 0.0
    with pytest.raises(FlinnError, match=r"L_G L_f\^1 h vanishes at 3 of 50 states"):
        AnalyticLinearization(_chain_system(g_scale_x1=True)).check_relative_degree(x)


@pytest.mark.parametrize("system", [C1(), C2(), C3(), C2().uncertain(), C3().uncertain()])
def test_phi_inverse_recovers_states(system: ControlAffineSystem) -> None:
    lin = AnalyticLinearization(system)
    x = _states(system, 100, seed=8)
    noise = torch.randn(x.shape, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    for guess in (x + 0.5 * noise, x + 3.0 * noise):
        recovered = lin.phi_inverse(lin.phi(x), guess)
        assert float((recovered - x).abs().max()) < 1e-10


def test_phi_inverse_reports_failure() -> None:
    # phi(x) = (x1, sin x2): z2 = 2 has no preimage
    system = FunctionSystem(
        f=lambda x: torch.stack([torch.sin(x[:, 1]), -x[:, 0]], 1),
        g=lambda x: torch.stack([torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])], 1),
        dim=2,
    )
    lin = AnalyticLinearization(system, newton_max_iter=20)
    z = torch.tensor([[0.1, 0.5], [0.2, 2.0], [0.3, 0.2]], dtype=torch.float64)
    with pytest.raises(FlinnError, match=r"did not converge at 1 of 3 points: max scaled resid"):
        lin.phi_inverse(z, torch.zeros(3, 2, dtype=torch.float64))
    x = lin.phi_inverse(z[[0, 2]], torch.zeros(2, 2, dtype=torch.float64))
    assert torch.allclose(lin.phi(x), z[[0, 2]], atol=1e-12, rtol=0)


@pytest.mark.parametrize("system", [C1(), C2(), C3()])
def test_linearization_gives_the_brunovsky_chain(system: ControlAffineSystem) -> None:
    # d/dt phi(x) along x' = f + g u equals A phi(x) + B v with v = input_to_v(x, u)
    lin = AnalyticLinearization(system)
    x = _states(system, 40, seed=10)
    u = torch.randn(40, generator=torch.Generator().manual_seed(11), dtype=torch.float64)
    z, jac = lin.phi_and_jacobian(x)
    v = lin.input_to_v(x, u)
    a, b = brunovsky(system.n)
    lhs = torch.einsum("bij,bj->bi", jac, system.dynamics(x, u))
    rhs = z @ torch.from_numpy(a).T + v[:, None] * torch.from_numpy(b).T
    assert float(((lhs - rhs).abs() / (1.0 + rhs.abs())).max()) < 1e-10
    # the input transformation inverts, and u = alpha + beta v
    assert torch.allclose(lin.v_to_input(x, v), u, rtol=1e-10, atol=1e-10)
    assert torch.allclose(lin.alpha(x) + lin.beta(x) * v, u, rtol=1e-10, atol=1e-10)


def test_c1_input_transformation_by_hand() -> None:
    c1 = C1()
    lin = AnalyticLinearization(c1)
    x = _states(c1, 16, seed=12)
    (_, _, l2), _ = _hand_c1(c1, x)
    assert torch.allclose(lin.alpha(x), -l2, rtol=1e-12, atol=1e-10)  # b = L_g L_f h = 1
    assert torch.allclose(lin.beta(x), torch.ones(16, dtype=torch.float64), atol=1e-15)


def test_brunovsky() -> None:
    for n in (1, 2, 4):
        a, b = brunovsky(n)
        assert a.shape == (n, n) and b.shape == (n, 1)
        assert np.linalg.matrix_rank(control.ctrb(a, b)) == n
        assert np.allclose(np.linalg.matrix_power(a, n), 0.0, atol=0.0)  # nilpotent chain
    with pytest.raises(FlinnError):
        brunovsky(0)


# -- m inputs ------------------------------------------------------------------------------


def _arm_reference(p: TwoLinkArm, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M(q)^-1 and -M^-1 (C q' + g + F q') at one state, from Spong et al.'s ch. 7 terms."""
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
    coriolis = np.array([[h * w2, h * w2 + h * w1], [-h * w1, 0.0]])
    phi2 = p.m2 * p.lc2 * p.gravity * math.cos(q1 + q2)
    phi1 = (p.m1 * p.lc1 + p.m2 * p.l1) * p.gravity * math.cos(q1) + phi2
    dq = np.array([w1, w2])
    inv = np.linalg.inv(np.array([[d11, d12], [d12, d22]]))
    bias = coriolis @ dq + np.array([phi1, phi2]) + np.array([p.b1 * w1, p.b2 * w2])
    return inv, -inv @ bias


@pytest.mark.parametrize("arm", [TwoLinkArm(), TwoLinkArm().uncertain()], ids=["true", "wrong"])
def test_arm_joint_outputs(arm: TwoLinkArm) -> None:
    x = _states(arm, 25, 0)
    assert vector_relative_degree(arm, x) == (2, 2)
    result = check_decoupling(arm, x)
    assert isinstance(result, Decoupling) and result.relative_degree == (2, 2)
    assert result.matrix.shape == (25, 2, 2) and result.drift.shape == (25, 2)
    for xi, a, b in zip(x.numpy(), result.matrix.numpy(), result.drift.numpy(), strict=True):
        inv, acc = _arm_reference(arm, xi)
        assert np.abs(a - inv).max() < 1e-10
        assert np.abs(b - acc).max() < 1e-10
    assert torch.equal(decoupling_matrix(arm, x, (2, 2)), result.matrix)


def test_the_wrong_arm_has_another_decoupling_matrix() -> None:
    x = _states(TwoLinkArm(), 10, 1)
    true = decoupling_matrix(TwoLinkArm(), x, (2, 2))
    wrong = decoupling_matrix(TwoLinkArm().uncertain(), x, (2, 2))
    assert (true - wrong).abs().max() > 1e-3


def test_arm_lie_derivatives_by_hand() -> None:
    arm = TwoLinkArm()
    x = _states(arm, 6, 2)
    q2 = default_outputs(arm)[1]
    values = lie_derivatives(arm, x, 2, q2)
    assert torch.equal(values[0], x[:, 1]) and torch.equal(values[1], x[:, 3])
    assert torch.allclose(values[2], arm.f(x)[:, 3], rtol=1e-14, atol=1e-13)
    rows = input_gain_rows(arm, x, 1, q2)
    assert torch.equal(rows[0], torch.zeros(6, 2, dtype=F64))
    assert torch.allclose(rows[1], arm.inverse_mass_matrix(x)[:, 1], rtol=1e-14, atol=0)


def _end_effector(arm: TwoLinkArm, length2: float = 1.0) -> tuple:
    def px(x: Tensor) -> Tensor:
        return arm.l1 * torch.cos(x[:, 0]) + length2 * torch.cos(x[:, 0] + x[:, 1])

    def py(x: Tensor) -> Tensor:
        return arm.l1 * torch.sin(x[:, 0]) + length2 * torch.sin(x[:, 0] + x[:, 1])

    return px, py


def test_end_effector_outputs_and_the_stretched_arm_singularity() -> None:
    # y = tip position: y'' = J(q) q'' + ..., so A = J(q) M(q)^-1, singular where
    # det J = l1 l2 sin q2 = 0 (arm stretched or folded).
    arm = TwoLinkArm()
    outputs = _end_effector(arm)
    x = _states(arm, 20, 3)
    x[:, 1] = x[:, 1].sign() * (0.3 + 0.5 * x[:, 1].abs())  # |q2| in [0.3, 1.9]: away from 0
    result = check_decoupling(arm, x, outputs=outputs)
    assert result.relative_degree == (2, 2)
    for xi, a in zip(x.numpy(), result.matrix.numpy(), strict=True):
        q1, q2 = xi[:2]
        s1, c1, s12, c12 = math.sin(q1), math.cos(q1), math.sin(q1 + q2), math.cos(q1 + q2)
        jac = np.array([[-s1 - s12, -s12], [c1 + c12, c12]])
        inv, _ = _arm_reference(arm, xi)
        assert np.abs(a - jac @ inv).max() < 1e-10
    x[4, 1] = 0.0  # stretched
    x[9, 1] = math.pi  # folded back
    with pytest.raises(SingularDecouplingError, match="singular at 2 of 20 sampled states"):
        check_decoupling(arm, x, outputs=outputs)


def test_mixed_chains_by_hand() -> None:
    s = MixedChains()
    x = _states(s, 30, 4)
    assert vector_relative_degree(s, x) == (2, 1) == s.indices
    result = check_decoupling(s, x)
    x1, x2, x3 = x.unbind(1)
    b3 = s.b0 + s.b1 * torch.cos(x1)
    expected = torch.zeros(30, 2, 2, dtype=F64)
    expected[:, 0, 0] = 1.0
    expected[:, 0, 1] = s.c + s.d2 * torch.cos(x3) * b3
    expected[:, 1, 1] = b3
    assert torch.allclose(result.matrix, expected, rtol=1e-14, atol=1e-15)
    f = s.f(x)
    drift1 = f[:, 1] + 3 * s.d1 * x1**2 * f[:, 0] + s.d2 * torch.cos(x3) * f[:, 2]
    assert torch.allclose(result.drift[:, 0], drift1, rtol=1e-13, atol=1e-12)
    assert torch.allclose(result.drift[:, 1], f[:, 2], rtol=1e-15, atol=0)
    assert bool((torch.linalg.det(result.matrix) >= 1.0 - 1e-12).all())


def test_one_input_decoupling_is_the_single_chain() -> None:
    system = C1()
    x = _states(system, 12, 5)
    result = check_decoupling(system, x)
    assert result.relative_degree == (2,)
    a, b = AnalyticLinearization(C1()).drift_and_gain(x)
    assert torch.allclose(result.drift[:, 0], a, rtol=1e-14, atol=1e-12)
    assert torch.allclose(result.matrix[:, 0, 0], b, rtol=1e-14, atol=0)


def test_repeated_output_is_singular() -> None:
    arm = TwoLinkArm()
    x = _states(arm, 8, 6)
    q1 = default_outputs(arm)[0]
    assert vector_relative_degree(arm, x, [q1, q1]) == (2, 2)
    with pytest.raises(SingularDecouplingError, match="singular at 8 of 8") as info:
        check_decoupling(arm, x, outputs=[q1, q1])
    assert isinstance(info.value, FlinnError) and isinstance(info.value, RelativeDegreeError)
    with pytest.raises(SingularDecouplingError, match="1 x 2"):
        check_decoupling(arm, x, outputs=[q1])


def test_ill_defined_relative_degree() -> None:
    s = MixedChains()
    x = _states(s, 10, 7)
    x[3, 2] = 0.0

    def square(y: Tensor) -> Tensor:  # L_G h = 2 x3 g3: zero where x3 = 0 only
        return y[:, 2] ** 2

    with pytest.raises(RelativeDegreeError, match="vanishes at 1 of 10 states"):
        vector_relative_degree(s, x, [square])
    with pytest.raises(RelativeDegreeError, match="no relative degree <= n = 3"):
        vector_relative_degree(s, x, [lambda y: 0.0 * y[:, 0]])
    x[5, 0] = math.nan
    with pytest.raises(RelativeDegreeError, match="not finite at 1 of 10"):
        vector_relative_degree(s, x)


@dataclass(frozen=True)
class _NoOutputs(ControlAffineSystem):
    state_names = ("x",)
    input_names = ("u",)
    output_states = ()

    def f(self, x: Tensor) -> Tensor:
        return -x

    def G(self, x: Tensor) -> Tensor:
        return torch.ones_like(x).unsqueeze(-1)


def test_mistakes() -> None:
    arm = TwoLinkArm()
    x = _states(arm, 4, 8)
    with pytest.raises(ArgumentError, match="shape"):
        vector_relative_degree(arm, x[:, :3])
    with pytest.raises(ArgumentError, match="tol"):
        vector_relative_degree(arm, x, tol=0.0)
    with pytest.raises(ArgumentError, match="relative_degree"):
        decoupling(arm, x, relative_degree=(2,))
    with pytest.raises(ArgumentError, match="relative_degree"):
        decoupling(arm, x, relative_degree=(2, 5))
    with pytest.raises(ArgumentError, match="outputs"):
        decoupling(arm, x, outputs=[])
    with pytest.raises(ArgumentError, match="order"):
        lie_derivatives(arm, x, -1, default_outputs(arm)[0])
    with pytest.raises(ArgumentError, match=r"\(batch,\)"):
        vector_relative_degree(arm, x, [lambda y: y])
    with pytest.raises(ArgumentError, match="no output_states"):
        vector_relative_degree(_NoOutputs(), torch.zeros(2, 1, dtype=F64))
    assert vector_relative_degree(_NoOutputs(), torch.ones(2, 1), [lambda y: y[:, 0]]) == (1,)


def test_the_jacobian_inverse_is_nan_where_a_state_blew_up() -> None:
    """A non-finite Jacobian (a rollout that diverged) gives NaN rows, not a LinAlgError;
    a singular one its pseudo-inverse, a regular one its inverse."""
    from flinn.analytic import _inverse

    jac = torch.stack(
        [
            torch.tensor([[2.0, 0.0], [0.0, 4.0]], dtype=torch.float64),
            torch.tensor([[1.0, 1.0], [1.0, 1.0]], dtype=torch.float64),
            torch.tensor([[float("nan"), 0.0], [0.0, 1.0]], dtype=torch.float64),
            torch.tensor([[float("inf"), 1.0], [1.0, 1.0]], dtype=torch.float64),
        ]
    )
    inv = _inverse(jac)
    assert torch.allclose(inv[0], torch.diag(torch.tensor([0.5, 0.25], dtype=torch.float64)))
    assert torch.allclose(inv[1], torch.linalg.pinv(jac[1]))
    assert bool(torch.isnan(inv[2:]).all())
