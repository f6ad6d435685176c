"""The paper's example systems C1, C2 and C3 (section IV.C), parameters as printed."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from .base import ControlAffineSystem, ExperimentDefaults

__all__ = ["C1", "C2", "C3"]


def _sign(a: float) -> float:
    """``torch.sign`` for a python float (0 at 0, NaN stays NaN)."""
    return a if a != a else float((a > 0) - (a < 0))


def _unit(x: Tensor, index: int, scale: float = 1.0) -> Tensor:
    """A constant input field ``scale * e_index`` of shape (batch, n)."""
    g = torch.zeros_like(x)
    g[:, index] = scale
    return g


@dataclass(frozen=True)
class C1(ControlAffineSystem):
    """Second-order synthetic system.

    x1' = x2 + d1 x1^3 + d2 x1,    x2' = u + d3 x1 sin(x2).
    """

    d1: float = -0.25
    d2: float = -0.01
    d3: float = -0.25

    name = "c1"
    state_names = ("x1", "x2")
    state_units = ("", "")
    initial_box = ((-10.0, -10.0), (10.0, 10.0))
    paper = ExperimentDefaults(trajectories=30, duration=2.0, rate=1000.0)

    def f(self, x: Tensor) -> Tensor:
        x1, x2 = x[:, 0], x[:, 1]
        return torch.stack(
            [x2 + self.d1 * x1**3 + self.d2 * x1, self.d3 * x1 * torch.sin(x2)], dim=1
        )

    def g(self, x: Tensor) -> Tensor:
        return _unit(x, 1)

    def scalar_dynamics(self, x: Sequence[float], u: float) -> tuple[float, ...]:
        """``f(x) + g(x) u`` for one state of python floats (the simulator's fast path for
        small batches; the same operations in the same order as :meth:`dynamics`)."""
        x1, x2 = x
        return x2 + self.d1 * (x1 * x1 * x1) + self.d2 * x1, self.d3 * x1 * math.sin(x2) + u

    def uncertain(self) -> C1:
        """The paper's analytic-baseline model: d1 = d3 = -0.255 and the d2 x1 term unknown."""
        return replace(self, d1=-0.255, d2=0.0, d3=-0.255)


@dataclass(frozen=True)
class C2(ControlAffineSystem):
    """Third-order synthetic system.

    x1' = d1 x2 + sin(x1),  x2' = d2 x3 + d3 sin(x1) cos(x2),  x3' = u - x1 x2 cos(x3).
    """

    d1: float = 0.25
    d2: float = 0.25
    d3: float = 0.25

    name = "c2"
    state_names = ("x1", "x2", "x3")
    state_units = ("", "", "")
    initial_box = ((-10.0, -10.0, -10.0), (10.0, 10.0, 10.0))
    paper = ExperimentDefaults(trajectories=3500, duration=2.0, rate=200.0)

    def f(self, x: Tensor) -> Tensor:
        x1, x2, x3 = x[:, 0], x[:, 1], x[:, 2]
        return torch.stack(
            [
                self.d1 * x2 + torch.sin(x1),
                self.d2 * x3 + self.d3 * torch.sin(x1) * torch.cos(x2),
                -x1 * x2 * torch.cos(x3),
            ],
            dim=1,
        )

    def g(self, x: Tensor) -> Tensor:
        return _unit(x, 2)

    def scalar_dynamics(self, x: Sequence[float], u: float) -> tuple[float, ...]:
        """``f(x) + g(x) u`` for one state of python floats (see :meth:`C1.scalar_dynamics`)."""
        x1, x2, x3 = x
        return (
            self.d1 * x2 + math.sin(x1),
            self.d2 * x3 + self.d3 * math.sin(x1) * math.cos(x2),
            -x1 * x2 * math.cos(x3) + u,
        )

    def uncertain(self) -> C2:
        """The paper's analytic-baseline model: d1 = d2 = 0.27 and the d3 term unknown."""
        return replace(self, d1=0.27, d2=0.27, d3=0.0)


@dataclass(frozen=True)
class C3(ControlAffineSystem):
    """Single-link robot with a flexible joint, nonlinear spring and joint friction.

    States: x1 = q1 (link angle, rad), x2 = q1' (rad/s), x3 = q2 (motor angle, rad),
    x4 = q2' (rad/s); input u is the motor torque (N m).

        x1' = x2,   x2' = -(M g l / I) sin(x1) - tau_spring / I,
        x3' = x4,   x4' = (tau_spring + u - tau_friction) / J,
        tau_spring   = sum_i k_i sgn(x1 - x3)^(i-1) (x1 - x3)^i,  i = 1..3,
        tau_friction = f_v x4 + f_c sgn(x4) + (f_s - f_v) exp(-(x4 / w_s)^2),

    the friction exactly as printed in the paper (note the Stribeck term carries no sign).
    """

    mass: float = 1.0
    length: float = 1.0
    gravity: float = 9.8
    inertia_link: float = 1.0
    inertia_motor: float = 0.2
    k1: float = 5.0
    k2: float = 2.0
    k3: float = 1.0
    f_v: float = 0.2
    f_c: float = 0.7
    f_s: float = 0.9
    w_s: float = 0.06

    name = "c3"
    state_names = ("x1", "x2", "x3", "x4")
    state_units = ("rad", "rad/s", "rad", "rad/s")
    smooth = False  # sgn(x4) in the friction
    initial_box = ((-math.pi, -3.0, -math.pi, -3.0), (math.pi, 3.0, math.pi, 3.0))
    paper = ExperimentDefaults(
        trajectories=1200, duration=2.0, rate=200.0, state_weights=(4.0, 1.0, 4.0, 1.0)
    )

    def spring_torque(self, x: Tensor) -> Tensor:
        """tau_spring (N m) for states (batch, 4), shape (batch,)."""
        d = x[:, 0] - x[:, 2]
        return self.k1 * d + self.k2 * torch.sign(d) * d**2 + self.k3 * d**3

    def friction_torque(self, x: Tensor) -> Tensor:
        """tau_friction (N m) for states (batch, 4), shape (batch,)."""
        w = x[:, 3]
        return (
            self.f_v * w
            + self.f_c * torch.sign(w)
            + (self.f_s - self.f_v) * torch.exp(-((w / self.w_s) ** 2))
        )

    def f(self, x: Tensor) -> Tensor:
        tau_s = self.spring_torque(x)
        tau_f = self.friction_torque(x)
        mgl = self.mass * self.gravity * self.length
        return torch.stack(
            [
                x[:, 1],
                -mgl / self.inertia_link * torch.sin(x[:, 0]) - tau_s / self.inertia_link,
                x[:, 3],
                (tau_s - tau_f) / self.inertia_motor,
            ],
            dim=1,
        )

    def g(self, x: Tensor) -> Tensor:
        return _unit(x, 3, 1.0 / self.inertia_motor)

    def scalar_dynamics(self, x: Sequence[float], u: float) -> tuple[float, ...]:
        """``f(x) + g(x) u`` for one state of python floats (see :meth:`C1.scalar_dynamics`)."""
        x1, x2, x3, x4 = x
        d = x1 - x3
        tau_s = self.k1 * d + self.k2 * _sign(d) * (d * d) + self.k3 * (d * d * d)
        q = x4 / self.w_s
        tau_f = self.f_v * x4 + self.f_c * _sign(x4) + (self.f_s - self.f_v) * math.exp(-(q * q))
        mgl = self.mass * self.gravity * self.length
        return (
            x2,
            -mgl / self.inertia_link * math.sin(x1) - tau_s / self.inertia_link,
            x4,
            (tau_s - tau_f) / self.inertia_motor + (1.0 / self.inertia_motor) * u,
        )

    def uncertain(self) -> C3:
        """The paper's analytic-baseline model: joint friction assumed zero."""
        return replace(self, f_v=0.0, f_c=0.0, f_s=0.0)
