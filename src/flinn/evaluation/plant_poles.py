"""The loop a controller closes on the true plant, linearized at an equilibrium.

A loop designed on a learned ``(A, B)`` has the designed poles on the *model*. On the plant it
has others, and the difference says why a loop misses its design: a slow or lightly damped
pair on the plant is a model error near the equilibrium (docs/closed_loop_notes.md, section
11). Single-input systems and :class:`~flinn.feedback.servo.ServoController` laws (the
learned and the analytic controllers).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..errors import ControlError
from ..simulate import rk4

__all__ = ["plant_loop_poles"]

#: Relative steps of the central differences (times ``max(1, |x|)`` per state and input): the
#: plant in float64, and the law, which a learned model evaluates in float32.
PLANT_STEP = 1e-6
LAW_STEP = 1e-3


def plant_loop_poles(
    system: Any, controller: Any, x_eq: np.ndarray, substeps: int = 4
) -> np.ndarray:
    """Continuous-time poles (1/s) of the sampled loop ``controller`` closes on ``system`` at
    the plant equilibrium ``x_eq`` ``(n,)``, complex ``(n + 1,)`` with an integrator (its
    state last) and ``(n,)`` without.

    The plant is held over ``controller.dt`` (RK4, ``substeps`` steps a period) and
    linearized by central differences around ``(x_eq, u_eq)``, ``u_eq`` the input that holds
    ``x_eq``; the law is linearized the same way, with its integrator at the value where it
    gives ``u_eq``. The discrete eigenvalues ``mu`` are returned as ``log(mu) / dt``, so they
    compare with the continuous poles a controller was designed for. Saturation is ignored:
    this is the loop near ``x_eq``. Raises ControlError if ``x_eq`` is not an equilibrium.
    """
    x_eq = np.asarray(x_eq, dtype=np.float64).reshape(-1)
    n, dt = x_eq.size, float(controller.dt)
    u_eq = _holding_input(system, x_eq)
    law = _Law(controller, u_eq, x_eq)

    def step(xu: np.ndarray) -> np.ndarray:
        x0 = torch.as_tensor(xu[None, :n], dtype=torch.float64)
        held = torch.tensor([xu[n]], dtype=torch.float64)
        return rk4(system, x0, lambda t: held, dt, 1, substeps)[0, 1].numpy()

    plant = _jacobian(step, np.r_[x_eq, u_eq], PLANT_STEP, "the plant")  # [A_d, b_d]
    k = _jacobian(lambda x: np.atleast_1d(law(x)), x_eq, LAW_STEP, "the control law")[0]
    a, b = plant[:, :n], plant[:, n]
    loop = a + np.outer(b, k)
    if law.k_q is not None:
        row = dt * np.eye(n)[controller.output]
        loop = np.block([[loop, (b * law.k_q)[:, None]], [row[None], np.ones((1, 1))]])
    return np.log(np.linalg.eigvals(loop).astype(complex)) / dt


def _jacobian(fn: Any, at: np.ndarray, step: float, what: str) -> np.ndarray:
    """Central-difference Jacobian of ``fn`` at ``at``; refused where relative steps of
    ``step`` and ``4 step`` disagree (a kink or a jump there, like C3's Coulomb friction at
    rest)."""

    def central(scale: float) -> np.ndarray:
        h = scale * np.maximum(1.0, np.abs(at))
        cols = [
            (fn(at + h[i] * e) - fn(at - h[i] * e)) / (2 * h[i])
            for i, e in enumerate(np.eye(at.size))
        ]
        return np.stack(cols, axis=1)

    fine, coarse = central(step), central(4 * step)
    if not np.allclose(fine, coarse, rtol=0.02, atol=1e-4 * max(1.0, np.abs(coarse).max())):
        raise ControlError(f"{what} is not differentiable at x_eq: the loop has no linearization")
    return fine


def _holding_input(system: Any, x_eq: np.ndarray) -> float:
    """The input ``u`` with ``f(x_eq) + g(x_eq) u = 0`` (least squares), checked."""
    x = torch.as_tensor(x_eq[None], dtype=torch.float64)
    f, g = (t.reshape(-1).numpy() for t in (system.f(x), system.g(x)))
    u = -float(g @ f) / float(g @ g)
    resid = float(np.abs(f + g * u).max())
    if resid > 1e-6 * max(1.0, float(np.abs(f).max())):
        raise ControlError(
            f"x_eq = {x_eq.tolist()} is not an equilibrium of the plant "
            f"(the best input leaves |x'| = {resid:.3g})"
        )
    return u


class _Law:
    """The unsaturated law near ``x_eq`` as ``u(x)``, with the integrator held where it gives
    ``u_eq`` (``k_q``: du/dq, None without an integrator)."""

    def __init__(self, controller: Any, u_eq: float, x_eq: np.ndarray) -> None:
        self.controller, self.q, self.k_q = controller, 0.0, None
        if controller.integral:
            u0, u1 = self._at(x_eq, 0.0), self._at(x_eq, 1.0)  # the law is affine in q
            self.k_q = u1 - u0
            if self.k_q == 0:
                raise ControlError("the integrator has no gain: its loop cannot be linearized")
            self.q = (u_eq - u0) / self.k_q

    def _at(self, x: np.ndarray, q: float) -> float:
        return float(self.controller.unsaturated_input(x[None], np.array([q]))[0])

    def __call__(self, x: np.ndarray) -> float:
        return self._at(x, self.q)
