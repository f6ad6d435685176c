"""Tests for the analytic feedback linearization: Lie derivatives, phi^{-1}, the chain."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import torch
from torch import Tensor

from flinn.analytic import (
    AnalyticLinearization,
    brunovsky,
    input_gains,
    lie_derivatives,
)
from flinn.errors import FlinnError
from flinn.systems import C1, C2, C3, ControlAffineSystem, FunctionSystem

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
    with pytest.raises(FlinnError, match=r"not n = 2: L_g L_f\^0 h is nonzero at 50 of 50"):
        AnalyticLinearization(_chain_system(g_first=True)).check_relative_degree(x)
    # wrong output for C1: h = x2 has relative degree 1
    c1 = C1()
    with pytest.raises(FlinnError, match="relative degree there is 1"):
        AnalyticLinearization(c1, output=lambda x: x[:, 1]).check_relative_degree(
            _states(c1, 20, seed=7)
        )
    # g = (0, x1): L_g L_f h = x1 vanishes at the sampled states with x1 = 0
    x[:3, 0] = 0.0
    with pytest.raises(FlinnError, match=r"L_g L_f\^1 h vanishes at 3 of 50"):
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
