"""Contract tests for every registered system and for user-defined systems."""

from __future__ import annotations

import math
from dataclasses import FrozenInstanceError

import pytest
import torch

from flinn.errors import ArgumentError
from flinn.systems import C1, C2, C3, FunctionSystem, get_system, register_system, system_names
from flinn.systems.registry import SYSTEMS


@pytest.fixture
def generator() -> torch.Generator:
    return torch.Generator().manual_seed(0)


@pytest.mark.parametrize("name", ["c1", "c2", "c3"])
def test_contract(name: str, generator: torch.Generator) -> None:
    system = get_system(name)
    x = system.sample_initial_states(7, generator)
    u = torch.randn(7, generator=generator, dtype=torch.float64)
    assert x.shape == (7, system.n)
    low, high = (torch.tensor(b, dtype=torch.float64) for b in system.initial_box)
    assert bool(((x >= low) & (x <= high)).all())
    for out in (system.f(x), system.g(x), system.dynamics(x, u)):
        assert out.shape == (7, system.n)
        assert out.dtype == torch.float64
        assert bool(torch.isfinite(out).all())
    # control-affine: dynamics is linear in u
    d0 = system.dynamics(x, torch.zeros(7, dtype=torch.float64))
    d1 = system.dynamics(x, u)
    assert torch.allclose(d1 - d0, system.g(x) * u[:, None], atol=1e-12)
    assert len(system.state_names) == len(system.state_units) == system.n
    assert system.paper is not None and system.paper.dt > 0


def test_c1_matches_paper_equations() -> None:
    s = C1()
    assert (s.d1, s.d2, s.d3) == (-0.25, -0.01, -0.25)
    x = torch.tensor([[2.0, -1.5]], dtype=torch.float64)
    x1, x2 = 2.0, -1.5
    expected = [x2 - 0.25 * x1**3 - 0.01 * x1, 3.0 - 0.25 * x1 * math.sin(x2)]
    assert torch.allclose(
        s.dynamics(x, torch.tensor([3.0], dtype=torch.float64))[0],
        torch.tensor(expected, dtype=torch.float64),
        atol=1e-14,
    )
    assert (s.paper.trajectories, s.paper.duration, s.paper.rate) == (30, 2.0, 1000.0)


def test_c2_matches_paper_equations() -> None:
    s = C2()
    x1, x2, x3, u = 0.7, -2.0, 1.3, 0.4
    out = s.dynamics(
        torch.tensor([[x1, x2, x3]], dtype=torch.float64), torch.tensor([u], dtype=torch.float64)
    )[0]
    expected = [
        0.25 * x2 + math.sin(x1),
        0.25 * x3 + 0.25 * math.sin(x1) * math.cos(x2),
        u - x1 * x2 * math.cos(x3),
    ]
    assert torch.allclose(out, torch.tensor(expected, dtype=torch.float64), atol=1e-14)
    assert (s.paper.trajectories, s.paper.rate) == (3500, 200.0)


def test_c3_matches_paper_equations() -> None:
    s = C3()
    x1, x2, x3, x4, u = 0.3, -1.0, -0.4, 0.05, 1.5
    d = x1 - x3
    tau_s = 5 * d + 2 * math.copysign(1, d) * d**2 + 1 * d**3
    tau_f = 0.2 * x4 + 0.7 * math.copysign(1, x4) + (0.9 - 0.2) * math.exp(-((x4 / 0.06) ** 2))
    expected = [x2, -9.8 * math.sin(x1) - tau_s, x4, (tau_s + u - tau_f) / 0.2]
    out = s.dynamics(
        torch.tensor([[x1, x2, x3, x4]], dtype=torch.float64),
        torch.tensor([u], dtype=torch.float64),
    )[0]
    assert torch.allclose(out, torch.tensor(expected, dtype=torch.float64), atol=1e-12)
    assert s.paper.state_weights == (4.0, 1.0, 4.0, 1.0)
    assert s.smooth is False


def test_uncertain_models_are_the_same_classes_with_other_numbers() -> None:
    assert C1().uncertain() == C1(d1=-0.255, d2=0.0, d3=-0.255)
    assert C2().uncertain() == C2(d1=0.27, d2=0.27, d3=0.0)
    c3u = C3().uncertain()
    x = torch.tensor([[0.1, 0.2, 0.3, 0.4]], dtype=torch.float64)
    assert float(c3u.friction_torque(x)[0]) == 0.0
    assert float(C3().friction_torque(x)[0]) != 0.0


def test_parameters_are_overridable_and_frozen() -> None:
    s = get_system("c1", d2=0.5)
    assert s == C1(d2=0.5)
    with pytest.raises(FrozenInstanceError):
        s.d1 = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="bad parameters for system 'c1'"):
        get_system("c1", nonsense=1.0)
    with pytest.raises(KeyError, match="unknown system 'c9'"):
        get_system("c9")


def test_user_system_in_a_few_lines_and_registry() -> None:
    pendulum = FunctionSystem(
        f=lambda x: torch.stack([x[:, 1], -torch.sin(x[:, 0])], dim=1),
        g=lambda x: torch.stack([torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])], dim=1),
        dim=2,
        name="pendulum",
    )
    x = torch.tensor([[math.pi / 2, 0.0]], dtype=torch.float64)
    out = pendulum.dynamics(x, torch.tensor([2.0], dtype=torch.float64))
    assert torch.allclose(out, torch.tensor([[0.0, 1.0]], dtype=torch.float64), atol=1e-14)
    assert pendulum.state_names == ("x1", "x2")
    try:
        register_system("pendulum", lambda: pendulum)
        assert "pendulum" in system_names()
        assert get_system("pendulum") is pendulum
        with pytest.raises(ValueError, match="already registered"):
            register_system("pendulum", lambda: pendulum)
    finally:
        SYSTEMS.pop("pendulum", None)
    with pytest.raises(ValueError, match="names has 1 entries"):
        FunctionSystem(f=pendulum.f, g=pendulum.g, dim=2, names=["a"])


@pytest.mark.parametrize(
    "call",
    [
        lambda: FunctionSystem(lambda x: x, lambda x: x, dim=0),
        lambda: FunctionSystem(lambda x: x, lambda x: x, dim=2, names=("a",)),
        lambda: FunctionSystem(lambda x: x, lambda x: x, dim=2, box=((0.0,), (1.0,))),
        lambda: FunctionSystem(lambda x: x, lambda x: x, dim=1, box=((1.0,), (0.0,))),
        lambda: register_system("c1", C1),
        lambda: get_system("c1", no_such_parameter=1.0),
        lambda: FunctionSystem(lambda x: x[:, 0], lambda x: x, dim=2).f(torch.zeros(3, 2)),
        lambda: FunctionSystem(lambda x: x, lambda x: x[..., None], dim=2).g(torch.zeros(3, 2)),
        lambda: FunctionSystem(lambda x: x.numpy(), lambda x: x, dim=2).f(torch.zeros(3, 2)),
    ],
    ids=[
        "dim",
        "names",
        "box",
        "box order",
        "registered",
        "parameters",
        "f shape",
        "g shape",
        "f numpy",
    ],
)
def test_bad_arguments_raise_argument_error(call):
    # ArgumentError is a FlinnError (one CLI line, exit 2) and still a ValueError.
    with pytest.raises(ArgumentError) as info:
        call()
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value)
