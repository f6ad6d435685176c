"""Vector relative degree and decoupling matrix by autodiff, against hand-derived references:
the two-link arm (M(q)^-1, and J(q) M(q)^-1 for the end-effector with its singularity), the
mixed-chains system, and the single-input module for C1."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from torch import Tensor

from flinn.analytic import AnalyticLinearization
from flinn.analytic_multi import (
    Decoupling,
    RelativeDegreeError,
    SingularDecouplingError,
    check_decoupling,
    decoupling,
    decoupling_matrix,
    default_outputs,
    input_gain_rows,
    output_lie_derivatives,
    vector_relative_degree,
)
from flinn.errors import ArgumentError, FlinnError
from flinn.systems import C1
from flinn.systems.multi_input import AsMultiInput, MixedChains, MultiInputSystem, TwoLinkArm

torch.set_num_threads(1)

F64 = torch.float64


def _states(system: MultiInputSystem, count: int, seed: int) -> Tensor:
    return system.sample_initial_states(count, torch.Generator().manual_seed(seed))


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
    values = output_lie_derivatives(arm, x, 2, q2)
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


def test_single_input_adapter_matches_the_single_input_module() -> None:
    system = AsMultiInput(C1())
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
class _NoOutputs(MultiInputSystem):
    state_names = ("x",)
    input_names = ("u",)

    def f(self, x: Tensor) -> Tensor:
        return -x

    def G(self, x: Tensor) -> Tensor:
        return torch.ones_like(x).unsqueeze(-1)

    def uncertain(self) -> _NoOutputs:
        return self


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
        output_lie_derivatives(arm, x, -1, default_outputs(arm)[0])
    with pytest.raises(ArgumentError, match=r"\(batch,\)"):
        vector_relative_degree(arm, x, [lambda y: y])
    with pytest.raises(ArgumentError, match="no output_states"):
        vector_relative_degree(_NoOutputs(), torch.zeros(2, 1, dtype=F64))
    assert vector_relative_degree(_NoOutputs(), torch.ones(2, 1), [lambda y: y[:, 0]]) == (1,)
