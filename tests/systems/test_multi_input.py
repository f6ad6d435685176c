"""Multi-input systems: the contract, the two-link arm against Spong's equations and energy,
the mixed-chains system by hand, one input as the m = 1 case of the one interface."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from flinn.brunovsky import controllability_indices
from flinn.errors import ArgumentError
from flinn.systems import C1, C3, ControlAffineSystem, FunctionSystem
from flinn.systems.multi_input import MixedChains, MultiInputSystem, TwoLinkArm

torch.set_num_threads(1)

SYSTEMS = [
    TwoLinkArm(),
    TwoLinkArm().uncertain(),
    MixedChains(),
    MixedChains().uncertain(),
    C1(),
    C3(),
]


def _ids(s: ControlAffineSystem) -> str:
    return repr(s)[:40]


@pytest.mark.parametrize("system", SYSTEMS, ids=_ids)
def test_contract(system: ControlAffineSystem) -> None:
    gen = torch.Generator().manual_seed(0)
    x = system.sample_initial_states(9, gen)
    u = torch.randn(9, system.m, generator=gen, dtype=torch.float64)
    low, high = (torch.tensor(b, dtype=torch.float64) for b in system.initial_box)
    assert x.shape == (9, system.n) and bool(((x >= low) & (x <= high)).all())
    assert system.f(x).shape == (9, system.n)
    assert system.G(x).shape == (9, system.n, system.m)
    for out in (system.f(x), system.G(x), system.dynamics(x, u)):
        assert out.dtype == torch.float64 and bool(torch.isfinite(out).all())
    # control-affine: dynamics is f + G u
    expected = system.f(x) + torch.einsum("bij,bj->bi", system.G(x), u)
    assert torch.allclose(system.dynamics(x, u), expected, rtol=1e-13, atol=1e-12)
    assert len(system.state_names) == len(system.state_units) == system.n
    assert len(system.input_names) == system.m
    assert len(system.input_box[0]) == len(system.input_box[1]) == system.m
    assert all(lo < hi for lo, hi in zip(*system.input_box, strict=True))
    assert sum(system.indices) == system.n and len(system.indices) == system.m
    assert len(system.output_states) == system.m
    assert system.paper is not None and system.paper.dt > 0
    assert type(system.uncertain()) is type(system)


@pytest.mark.parametrize("system", [TwoLinkArm(), MixedChains(), C1()], ids=_ids)
def test_the_uncertain_model_is_wrong(system: ControlAffineSystem) -> None:
    gen = torch.Generator().manual_seed(4)
    x = system.sample_initial_states(9, gen)
    u = torch.randn(9, system.m, generator=gen, dtype=torch.float64)
    assert system.uncertain() != system
    assert not torch.allclose(system.uncertain().dynamics(x, u), system.dynamics(x, u))


@pytest.mark.parametrize("system", SYSTEMS, ids=_ids)
def test_bad_input_shapes(system: ControlAffineSystem) -> None:
    x = torch.zeros(3, system.n, dtype=torch.float64)
    wrong = [torch.zeros(3, system.m + 1), torch.zeros(2, system.m), torch.zeros(2)]
    for u in wrong + ([torch.zeros(3)] if system.m > 1 else []):
        with pytest.raises(ArgumentError, match="u must have shape"):
            system.dynamics(x, u.double())


def test_frozen_parameters() -> None:
    arm = TwoLinkArm()
    with pytest.raises(dataclasses.FrozenInstanceError):
        arm.m2 = 2.0  # type: ignore[misc]
    assert dataclasses.replace(arm, m2=2.0).m2 == 2.0


# -- the two-link arm ------------------------------------------------------------------------


def _spong(p: TwoLinkArm, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M (2, 2), C (2, 2) and g (2,) at one state, typed from Spong et al., ch. 7."""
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
    mass = np.array([[d11, d12], [d12, d22]])
    coriolis = np.array([[h * w2, h * w2 + h * w1], [-h * w1, 0.0]])
    phi2 = p.m2 * p.lc2 * p.gravity * math.cos(q1 + q2)
    phi1 = (p.m1 * p.lc1 + p.m2 * p.l1) * p.gravity * math.cos(q1) + phi2
    return mass, coriolis, np.array([phi1, phi2])


@pytest.mark.parametrize("arm", [TwoLinkArm(), TwoLinkArm(m1=2.0, lc1=0.3, l1=0.7, b1=0.5)])
def test_arm_satisfies_the_euler_lagrange_equations(arm: TwoLinkArm) -> None:
    gen = torch.Generator().manual_seed(1)
    x = arm.sample_initial_states(20, gen)
    u = 10.0 * torch.randn(20, 2, generator=gen, dtype=torch.float64)
    dx = arm.dynamics(x, u).numpy()
    friction = np.diag([arm.b1, arm.b2])
    for xi, ui, dxi in zip(x.numpy(), u.numpy(), dx, strict=True):
        mass, coriolis, grav = _spong(arm, xi)
        dq, ddq = xi[2:], dxi[2:]
        assert np.allclose(dxi[:2], dq, rtol=0, atol=0)
        residual = mass @ ddq + coriolis @ dq + grav + friction @ dq - ui
        assert np.abs(residual).max() < 1e-11
    m = arm.mass_matrix(x)
    assert torch.allclose(m @ arm.inverse_mass_matrix(x), torch.eye(2).double(), atol=1e-13)
    assert bool((torch.linalg.eigvalsh(m) > 0).all())


def test_arm_energy_balance() -> None:
    # dE/dt = dq . tau - b1 dq1^2 - b2 dq2^2, E = dq^T M dq / 2 + potential, along any motion:
    # checks M, C (through the skew-symmetry of M' - 2C) and g in one identity.
    arm = TwoLinkArm()
    gen = torch.Generator().manual_seed(2)
    x = arm.sample_initial_states(30, gen).requires_grad_(True)
    u = 5.0 * torch.randn(30, 2, generator=gen, dtype=torch.float64)
    q1, q2, dq = x[:, 0], x[:, 1], x[:, 2:]
    kinetic = 0.5 * torch.einsum("bi,bij,bj->b", dq, arm.mass_matrix(x), dq)
    g0 = arm.gravity
    potential = (arm.m1 * arm.lc1 + arm.m2 * arm.l1) * g0 * torch.sin(q1) + arm.m2 * arm.lc2 * (
        g0 * torch.sin(q1 + q2)
    )
    (grad,) = torch.autograd.grad((kinetic + potential).sum(), x)
    d_energy = (grad * arm.dynamics(x, u)).sum(dim=1)
    power = (dq * u).sum(dim=1) - arm.b1 * dq[:, 0] ** 2 - arm.b2 * dq[:, 1] ** 2
    assert torch.allclose(d_energy, power.detach(), rtol=1e-12, atol=1e-11)


def test_arm_equilibria() -> None:
    arm = TwoLinkArm()
    up_down = torch.tensor(
        [[math.pi / 2, 0, 0, 0], [-math.pi / 2, 0, 0, 0], [math.pi / 2, math.pi, 0, 0]],
        dtype=torch.float64,
    )
    assert torch.allclose(arm.f(up_down), torch.zeros(3, 4).double(), atol=1e-14)
    # horizontal and at rest: gravity torques (m1 lc1 + m2 l1 + m2 lc2) g0 and m2 lc2 g0 hold it
    flat = torch.zeros(1, 4, dtype=torch.float64)
    hold = torch.tensor([[1.5 * 9.81 + 0.5 * 9.81, 0.5 * 9.81]], dtype=torch.float64)
    assert torch.allclose(arm.dynamics(flat, hold), torch.zeros(1, 4).double(), atol=1e-13)


def test_arm_uncertain_model() -> None:
    arm = TwoLinkArm()
    wrong = arm.uncertain()
    assert wrong.m2 == pytest.approx(1.1 * arm.m2, rel=1e-15)
    assert wrong.b1 == wrong.b2 == 0.0
    changed = {
        f.name for f in dataclasses.fields(arm) if getattr(arm, f.name) != getattr(wrong, f.name)
    }
    assert changed == {"m2", "b1", "b2"}


def test_linearizations_have_the_stated_indices() -> None:
    # Jacobian linearization at an equilibrium (arm hanging; mixed chains at 0)
    for system, x0 in [
        (TwoLinkArm(), [-math.pi / 2, 0.0, 0.0, 0.0]),
        (MixedChains(), [0.0, 0.0, 0.0]),
    ]:
        x = torch.tensor([x0], dtype=torch.float64)
        a = torch.autograd.functional.jacobian(lambda y, s=system: s.f(y)[0], x)[:, 0]
        b = system.G(x)[0]
        assert controllability_indices(a.numpy(), b.numpy()) == system.indices


# -- mixed chains ----------------------------------------------------------------------------


def test_mixed_chains_by_hand() -> None:
    s = MixedChains(d1=-0.3, d2=0.7, d3=-0.2, d4=1.5, d5=0.4, c=0.3, b0=2.5, b1=-1.0)
    x1, x2, x3 = 0.8, -1.3, 0.4
    u1, u2 = 0.6, -2.0
    expected = [
        x2 - 0.3 * x1**3 + 0.7 * math.sin(x3),
        -0.2 * x1 * math.sin(x2) + u1 + 0.3 * u2,
        -1.5 * x3 + 0.4 * x1 * x2 + (2.5 - math.cos(x1)) * u2,
    ]
    x = torch.tensor([[x1, x2, x3]], dtype=torch.float64)
    u = torch.tensor([[u1, u2]], dtype=torch.float64)
    assert np.allclose(s.dynamics(x, u)[0].numpy(), expected, rtol=1e-14, atol=1e-15)
    wrong = s.uncertain()
    assert (wrong.d1, wrong.d3, wrong.d5) == (-0.255, -0.255, 0.0)
    assert (wrong.d2, wrong.d4, wrong.c, wrong.b0, wrong.b1) == (0.7, 1.5, 0.3, 2.5, -1.0)


# -- one input: the m = 1 case -----------------------------------------------------------------


@pytest.mark.parametrize("system", [C1(), C3()], ids=["c1", "c3"])
def test_one_input_is_one_chain(system: C1 | C3) -> None:
    assert (system.m, system.indices, system.output_states) == (1, (system.n,), (0,))
    assert system.input_box == ((-1.0,), (1.0,)) and system.input_names == ("u",)
    gen = torch.Generator().manual_seed(3)
    x = system.sample_initial_states(8, gen)
    u = torch.randn(8, generator=gen, dtype=torch.float64)
    assert torch.equal(system.G(x)[:, :, 0], system.g(x))
    # (batch,) and (batch, 1) are the same input, and the floats are the pre-merge
    # single-input formula f + g u, bit for bit
    assert torch.equal(system.dynamics(x, u), system.dynamics(x, u[:, None]))
    assert torch.equal(system.dynamics(x, u), system.f(x) + system.g(x) * u[:, None])


def test_g_is_for_one_input_and_a_system_needs_an_input_field() -> None:
    x = torch.zeros(2, 4, dtype=torch.float64)
    with pytest.raises(ArgumentError, match="two-link-arm has 2 inputs: use G"):
        TwoLinkArm().g(x)

    class Drift(ControlAffineSystem):
        state_names = ("x",)

        def f(self, x: torch.Tensor) -> torch.Tensor:
            return x

    with pytest.raises(NotImplementedError, match="neither g"):
        Drift().G(torch.zeros(1, 1))
    pendulum = FunctionSystem(lambda x: -x, lambda x: torch.ones_like(x), dim=2)
    assert pendulum.G(torch.zeros(5, 2)).shape == (5, 2, 1) and pendulum.m == 1


def test_the_old_base_name_is_the_one_interface() -> None:
    assert MultiInputSystem is ControlAffineSystem
    assert isinstance(TwoLinkArm(), ControlAffineSystem)
