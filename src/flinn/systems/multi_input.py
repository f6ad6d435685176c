"""Two control-affine systems with two inputs: the two-link arm and the mixed chains.

Both are :class:`~flinn.systems.base.ControlAffineSystem` s that define ``G(x)`` (batch, n, m)
and their inputs; ``MultiInputSystem`` is a deprecated name of that one interface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from .base import ControlAffineSystem, ExperimentDefaults

__all__ = ["MixedChains", "TwoLinkArm"]

#: Deprecated: the one interface is :class:`~flinn.systems.base.ControlAffineSystem`.
MultiInputSystem = ControlAffineSystem


@dataclass(frozen=True)
class TwoLinkArm(ControlAffineSystem):
    """The planar two-link (elbow) manipulator in a vertical plane, one torque per joint.

    ``M(q) q'' + C(q, q') q' + g(q) + F q' = tau``, as in Spong, Hutchinson and Vidyasagar,
    *Robot Modeling and Control* (Wiley 2006), ch. 7 (the planar elbow manipulator), with
    viscous joint friction ``F = diag(b1, b2)`` added. ``q1`` is link 1's angle from the
    horizontal, ``q2`` link 2's angle relative to link 1, gravity ``-y``; with
    ``a = m1 lc1^2 + m2 (l1^2 + lc2^2) + I1 + I2``, ``b = m2 l1 lc2``, ``d = m2 lc2^2 + I2``:

        M = [[a + 2 b cos q2, d + b cos q2], [d + b cos q2, d]],
        C q' = b sin q2 [-(2 q1' q2' + q2'^2), q1'^2],
        g = [(m1 lc1 + m2 l1) g0 cos q1 + m2 lc2 g0 cos(q1 + q2), m2 lc2 g0 cos(q1 + q2)].

    States ``x = (q1, q2, q1', q2')`` (rad, rad/s), inputs ``u = (tau1, tau2)`` (N m), so
    ``f = (q', -M^{-1} (C q' + g + F q'))`` and ``G = [[0], [M^{-1}]]``. ``det M = a d - d^2
    - b^2 cos^2 q2 > 0`` for physical parameters, so ``M^{-1}`` is written in closed form.

    Defaults: two uniform 1 m rods of 1 kg (``lc = 0.5`` m, ``I = m l^2 / 12`` about the
    centre of mass), ``g0 = 9.81`` m/s^2, ``b1 = b2 = 0.1`` N m s/rad. Link 2's length enters
    only through ``lc2`` and ``I2``, so it is not a field.
    """

    m1: float = 1.0
    m2: float = 1.0
    l1: float = 1.0
    lc1: float = 0.5
    lc2: float = 0.5
    inertia1: float = 1.0 / 12.0
    inertia2: float = 1.0 / 12.0
    gravity: float = 9.81
    b1: float = 0.1
    b2: float = 0.1

    name = "two-link-arm"
    state_names = ("q1", "q2", "dq1", "dq2")
    state_units = ("rad", "rad", "rad/s", "rad/s")
    input_names = ("tau1", "tau2")
    input_units = ("N m", "N m")
    initial_box = ((-math.pi, -math.pi, -2.0, -2.0), (math.pi, math.pi, 2.0, 2.0))
    # Static gravity torques reach 19.6 N m at joint 1 and 4.9 N m at joint 2. Unforced, the
    # arm is a double pendulum: from the initial box it swings to |q2'| ~ 25 rad/s within
    # 2 s. With these scales (one unit of the paper's excitation; its |s| is below ~3 for
    # 95 % of the time) the torques reach ~12 and ~5 N m, near the gravity torques, and the
    # 95th percentile of |x| over 2 s is about (6, 8, 7, 14); scales (10, 5) N m tripled
    # that of q2 (measured on 40 trajectories).
    input_box = ((-4.0, -1.5), (4.0, 1.5))
    output_states = (0, 1)
    indices = (2, 2)
    paper = ExperimentDefaults(trajectories=200, duration=2.0, rate=200.0)

    def _mass_entries(self, x: Tensor) -> tuple[Tensor, Tensor, float]:
        """``M11``, ``M12`` (batch,) and the constant ``M22`` (kg m^2) at states (batch, 4)."""
        a, b, d = self._inertia_constants()
        c2 = torch.cos(x[:, 1])
        return a + 2.0 * b * c2, d + b * c2, d

    def mass_matrix(self, x: Tensor) -> Tensor:
        """``M(q)`` (kg m^2) for states (batch, 4), shape (batch, 2, 2)."""
        m11, m12, d = self._mass_entries(x)
        m22 = torch.full_like(m11, d)
        return torch.stack([torch.stack([m11, m12], -1), torch.stack([m12, m22], -1)], -2)

    def inverse_mass_matrix(self, x: Tensor) -> Tensor:
        """``M(q)^{-1}`` (1 / (kg m^2)) in closed form, shape (batch, 2, 2)."""
        m11, m12, d = self._mass_entries(x)
        det = m11 * d - m12 * m12
        i11 = torch.full_like(m11, d) / det
        i12 = -m12 / det
        i22 = m11 / det
        return torch.stack([torch.stack([i11, i12], -1), torch.stack([i12, i22], -1)], -2)

    def bias_torques(self, x: Tensor) -> Tensor:
        """``C(q, q') q' + g(q) + F q'`` (N m) for states (batch, 4), shape (batch, 2)."""
        _, b, _ = self._inertia_constants()
        q1, q2, w1, w2 = x.unbind(1)
        h = b * torch.sin(q2)
        g0 = self.gravity
        g12 = self.m2 * self.lc2 * g0 * torch.cos(q1 + q2)
        g1 = (self.m1 * self.lc1 + self.m2 * self.l1) * g0 * torch.cos(q1) + g12
        tau1 = -h * (2.0 * w1 * w2 + w2 * w2) + g1 + self.b1 * w1
        tau2 = h * w1 * w1 + g12 + self.b2 * w2
        return torch.stack([tau1, tau2], dim=1)

    def f(self, x: Tensor) -> Tensor:
        acc = -(self.inverse_mass_matrix(x) @ self.bias_torques(x).unsqueeze(-1)).squeeze(-1)
        return torch.cat([x[:, 2:], acc], dim=1)

    def G(self, x: Tensor) -> Tensor:
        return torch.cat([x.new_zeros(x.shape[0], 2, 2), self.inverse_mass_matrix(x)], dim=1)

    def uncertain(self) -> TwoLinkArm:
        """The baseline's model: link 2's mass 10 % high (its ``I2`` kept), no friction."""
        return replace(self, m2=1.1 * self.m2, b1=0.0, b2=0.0)

    def _inertia_constants(self) -> tuple[float, float, float]:
        a = (
            self.m1 * self.lc1**2
            + self.m2 * (self.l1**2 + self.lc2**2)
            + self.inertia1
            + self.inertia2
        )
        b = self.m2 * self.l1 * self.lc2
        d = self.m2 * self.lc2**2 + self.inertia2
        return a, b, d


@dataclass(frozen=True)
class MixedChains(ControlAffineSystem):
    """A synthetic two-input system with unequal controllability indices (2, 1).

    The smallest system on which a block Brunovsky target differs from equal chains: the
    paper's C1 (Goswami et al., ACC 2023, sec. IV.C) driven by ``u1``, coupled both ways to a
    first-order state ``x3`` with its own, state-dependent input gain:

        x1' = x2 + d1 x1^3 + d2 sin(x3),
        x2' = d3 x1 sin(x2) + u1 + c u2,
        x3' = -d4 x3 + d5 x1 x2 + (b0 + b1 cos x1) u2.

    With outputs ``(x1, x3)`` the vector relative degree is (2, 1) and the decoupling matrix
    ``[[1, c + d2 cos(x3) (b0 + b1 cos x1)], [0, b0 + b1 cos x1]]`` has determinant
    ``b0 + b1 cos x1 >= b0 - |b1| = 1``: ``(x1, L_f x1, x3)`` linearizes it globally.
    Dimensionless, like C1.
    """

    d1: float = -0.25
    d2: float = 0.5
    d3: float = -0.25
    d4: float = 1.0
    d5: float = 0.1
    c: float = 0.2
    b0: float = 2.0
    b1: float = 1.0

    name = "mixed-chains"
    state_names = ("x1", "x2", "x3")
    state_units = ("", "", "")
    input_names = ("u1", "u2")
    input_units = ("", "")
    initial_box = ((-5.0, -5.0, -3.0), (5.0, 5.0, 3.0))
    input_box = ((-1.0, -1.0), (1.0, 1.0))  # the paper's C1 excitation, per input
    output_states = (0, 2)
    indices = (2, 1)
    paper = ExperimentDefaults(trajectories=100, duration=2.0, rate=200.0)

    def f(self, x: Tensor) -> Tensor:
        x1, x2, x3 = x.unbind(1)
        return torch.stack(
            [
                x2 + self.d1 * x1**3 + self.d2 * torch.sin(x3),
                self.d3 * x1 * torch.sin(x2),
                -self.d4 * x3 + self.d5 * x1 * x2,
            ],
            dim=1,
        )

    def G(self, x: Tensor) -> Tensor:
        g = x.new_zeros(x.shape[0], 3, 2)
        g[:, 1, 0] = 1.0
        g[:, 1, 1] = self.c
        g[:, 2, 1] = self.b0 + self.b1 * torch.cos(x[:, 0])
        return g

    def uncertain(self) -> MixedChains:
        """The baseline's model: C1's ``d1 = d3 = -0.255`` and the ``d5 x1 x2`` coupling
        unknown."""
        return replace(self, d1=-0.255, d3=-0.255, d5=0.0)
