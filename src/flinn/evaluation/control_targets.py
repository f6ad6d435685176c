"""What the closed-loop benchmark regulates to and tracks: equilibria, references, poles.

Per built-in system: the default continuous poles (:data:`DEFAULT_POLES`) and the non-zero
equilibrium (:data:`EQUILIBRIUM_OUTPUT` for one input, :data:`EQUILIBRIUM_OUTPUTS` for
several); for any system: the equilibrium with given output values (Gauss-Newton with autograd
Jacobians) and the state trajectory of a smooth reference for the first output (through the
exact model's linearization).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..analytic import AnalyticLinearization
from ..errors import FlinnError
from ..feedback import BlockLinearization
from ..systems.base import ControlAffineSystem

__all__ = [
    "DEFAULT_POLES",
    "EQUILIBRIUM_OUTPUT",
    "EQUILIBRIUM_OUTPUTS",
    "SineReference",
    "default_poles",
    "equilibrium_at",
    "equilibrium_at_outputs",
    "gauss_newton",
    "reference_states",
    "reference_states_multi",
]

#: Output value of each built-in system's non-zero equilibrium (x1, state units): inside half
#: the training box, with an equilibrium input well inside the training input range.
EQUILIBRIUM_OUTPUT = {"c1": 2.0, "c2": 0.5, "c3": 0.2}
#: Continuous poles (1/s) per system. C1: the issue's -3, -4 /s. C2, C3: a few times slower
#: than the data's fastest content (the multi-sine excitation) and within what +-4.5 of input
#: can deliver from half the box (see docs/closed_loop_notes.md).
DEFAULT_POLES = {
    "c1": (-3.0, -4.0),
    "c2": (-2.0, -2.5, -3.0),
    "c3": (-4.0, -5.0, -6.0, -7.0),
    # Two-link arm, -2 and -2.5 /s per joint (each pole twice: control.place gives the
    # decoupled gain, the same response per joint). From half the box (0.5 pi rad off) a
    # faster pair asks for several times the training torques (+-18, +-8 N m) at the start.
    "two-link-arm": (-2.0, -2.5, -2.0, -2.5),
    # Mixed chains: C1's -3, -4 /s on the (x1, x2) chain and -3 /s on x3 (its input gain
    # b0 + b1 cos x1 >= 1 with +-4 of training input reaches it easily).
    "mixed-chains": (-3.0, -4.0, -3.0),
}
#: Output values (one per input, at ``output_states``) of each built-in multi-input system's
#: non-zero equilibrium. Arm: link 1 at -1.2 rad (0.37 rad above hanging), elbow at 0.5 rad;
#: its gravity torques (9.1, 3.8) N m are about half the training torque range (the origin,
#: the arm held horizontal, needs (19.6, 4.9) N m, at the edge of that range). Mixed chains:
#: x1 = 2 as C1's, x3 = 0.5, with inputs (0.47, 0.09).
EQUILIBRIUM_OUTPUTS = {"two-link-arm": (-1.2, 0.5), "mixed-chains": (2.0, 0.5)}


def default_poles(system: ControlAffineSystem) -> list[float]:
    """Continuous poles (1/s) for ``system``: :data:`DEFAULT_POLES` for a built-in one, else
    ``-2, -2.5, -3, ...`` (``n`` of them)."""
    chosen = DEFAULT_POLES.get(getattr(system, "name", ""))
    return list(chosen) if chosen is not None else [-2.0 - 0.5 * i for i in range(system.n)]


def equilibrium_at(
    system: ControlAffineSystem, value: float, output: int = 0, guess: Sequence[float] | None = None
) -> tuple[np.ndarray, float]:
    """An equilibrium ``(x_eq (n,), u_eq)`` of ``system`` with ``x_eq[output] = value``.

    Solves ``f(x) + g(x) u = 0``, ``x[output] = value`` (``n + 1`` equations, ``n + 1``
    unknowns) by damped Gauss-Newton with autograd Jacobians, from ``guess`` (default:
    ``value`` in the output, 0 elsewhere). Raises :class:`FlinnError` if it does not converge.
    """
    n = system.n

    def equations(p: torch.Tensor) -> torch.Tensor:
        r = system.dynamics(p[:n][None], p[n:])[0]
        return torch.cat([r, (p[output] - value)[None]])

    p = np.zeros(n + 1)
    if guess is not None:
        p[:n] = np.asarray(guess, dtype=np.float64)
    p[output] = value
    p, res = gauss_newton(equations, p, 1 + abs(value))
    if not np.abs(res).max() <= 1e-9 * (1 + abs(value)):
        raise FlinnError(
            f"no equilibrium of {system!r} with x[{output}] = {value} found "
            f"(residual {np.abs(res).max():.3g})"
        )
    return p[:n].copy(), float(p[n])


def equilibrium_at_outputs(
    system: Any, values: Sequence[float], guess: Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """An equilibrium ``(x_eq (n,), u_eq (m,))`` of a system with ``m >= 2`` inputs whose
    outputs ``x[system.output_states]`` are ``values`` (one per input).

    Solves ``f(x) + G(x) u = 0`` with the ``m`` outputs fixed (``n + m`` equations and
    unknowns) by the damped Gauss-Newton of :func:`equilibrium_at`, from ``guess`` (default:
    the outputs at ``values``, 0 elsewhere). Raises :class:`FlinnError` if it does not
    converge.
    """
    n, m = system.n, system.m
    outs = list(system.output_states)
    target = np.asarray(values, dtype=np.float64).reshape(-1)
    if target.shape != (m,) or len(outs) != m:
        raise FlinnError(f"values: give {m} output values (one per input), got {list(values)}")
    scale = 1.0 + float(np.abs(target).max())

    def equations(p: torch.Tensor) -> torch.Tensor:
        r = system.dynamics(p[:n][None], p[n:][None])[0]
        return torch.cat([r, p[outs] - torch.as_tensor(target)])

    p = np.zeros(n + m)
    if guess is not None:
        p[:n] = np.asarray(guess, dtype=np.float64)
    p[outs] = target
    p, res = gauss_newton(equations, p, scale)
    if not np.abs(res).max() <= 1e-9 * scale:
        raise FlinnError(
            f"no equilibrium of {system!r} with outputs {target.tolist()} found "
            f"(residual {np.abs(res).max():.3g})"
        )
    return p[:n].copy(), p[n:].copy()


def gauss_newton(
    equations: Callable[[torch.Tensor], torch.Tensor], p: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Damped Gauss-Newton on ``equations(p) = 0`` from ``p`` (n,), each step halved until
    the residual decreases: the last iterate and its residual. Stops below ``1e-12 * scale``,
    at a residual that is not finite, or after 100 steps."""

    def residual(q: np.ndarray) -> np.ndarray:
        return equations(torch.as_tensor(q)).detach().numpy()

    res = residual(p)
    for _ in range(100):
        if np.abs(res).max() <= 1e-12 * scale or not np.isfinite(res).all():
            break
        # Autograd, not finite differences: these step across a kink such as C3's sgn(x4).
        jac = torch.autograd.functional.jacobian(equations, torch.as_tensor(p)).numpy()
        try:
            step = np.linalg.lstsq(jac, -res, rcond=None)[0]
        except np.linalg.LinAlgError:  # values so large that the Jacobian is not finite
            break
        t = 1.0
        while t > 1e-6:
            cand = p + t * step
            # A component zero to rounding is set to zero: at a kink (C3's sgn(x4)) the
            # equilibrium sits exactly on it, and 1e-17 would switch the friction on.
            cand[np.abs(cand) < 1e-13] = 0.0
            r_new = residual(cand)
            if np.linalg.norm(r_new) < np.linalg.norm(res):
                p, res = cand, r_new
                break
            t *= 0.5
        else:
            break
    return p, res


@dataclass(frozen=True)
class SineReference:
    """``r(t) = offset + amplitude sin(omega t)`` for the output, with its derivatives."""

    offset: float
    amplitude: float
    omega: float

    def derivatives(self, t: np.ndarray, order: int) -> np.ndarray:
        """``[r, r', ..., r^(order)]`` at times ``t`` ``(T,)``, shape ``(T, order + 1)``."""
        cols = []
        for k in range(order + 1):
            phase = np.sin(self.omega * t + k * math.pi / 2)
            cols.append(self.amplitude * self.omega**k * phase + (self.offset if k == 0 else 0))
        return np.stack(cols, axis=1)


def reference_states(
    system: ControlAffineSystem, ref: SineReference, times: np.ndarray
) -> np.ndarray:
    """The state trajectory ``(T, n)`` of ``system`` whose output ``x1`` is ``r(t)``.

    By flatness: ``x_ref = phi^{-1}(r, r', ..., r^(n-1))`` through the analytic linearization
    of the true model (``h = x1`` has relative degree ``n`` for C1-C3). Every controller in
    the benchmark gets the same reference states; each maps them through its own
    linearization (``z_ref = phi(x_ref)``) and its own feed-forward.
    """
    lin = AnalyticLinearization(system)
    z = torch.as_tensor(ref.derivatives(times, system.n - 1))
    guess = torch.zeros_like(z)
    guess[:, 0] = z[:, 0]
    x = lin.phi_inverse(z, guess)
    return x.numpy()


def reference_states_multi(
    system: Any, ref: SineReference, times: np.ndarray, x_eq: np.ndarray
) -> np.ndarray:
    """The state trajectory ``(T, n)`` of an ``m``-input system whose first output follows
    ``r(t)`` while the other outputs hold their values at ``x_eq``.

    By flatness, through the true model's block linearization
    (:class:`~flinn.feedback.BlockLinearization`): ``z`` is ``(r, r', ..., r^(r_1 - 1))`` on
    the first chain and ``(y_i, 0, ..., 0)`` on the others, and ``x_ref = phi^{-1}(z)``.
    """
    lin = BlockLinearization(system)
    eq = np.asarray(x_eq, dtype=np.float64).reshape(-1)
    cols = []
    for i, (out, r) in enumerate(zip(lin.outputs, lin.relative_degree, strict=True)):
        if i == 0:
            cols.append(ref.derivatives(times, r - 1))
        else:
            chain = np.zeros((len(times), r))
            chain[:, 0] = eq[out]
            cols.append(chain)
    z = torch.as_tensor(np.concatenate(cols, axis=1))
    guess = torch.as_tensor(np.broadcast_to(eq, z.shape).copy())
    return lin.phi_inverse(z, guess).numpy()
