"""Nonlinear MPC of the *true* system with CasADi and IPOPT: the anchor the learned MPC is
measured against.

The same problem as :class:`~flinn.feedback.mpc.MPCController`'s, on the known model: ``N``
moves of ``u`` held ``p`` samples each, the plant integrated by RK4 (multiple shooting), the
stage cost ``(x - x_eq)' Q (x - x_eq) + (u - u_eq)' R (u - u_eq)`` per move, a terminal ``P``
from the Riccati equation of the plant's zero-order-hold linearisation at ``x_eq`` (lifted to
the move), hard input and state limits. Each solve is warm-started from the previous one,
shifted, primal and dual (:data:`IPOPT_OPTIONS`). Needs ``pip install casadi``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.linalg
import torch

from ..errors import ControlError
from ..systems.multi_input import TwoLinkArm
from ..systems.paper import C1, C3

__all__ = ["IPOPT_OPTIONS", "TrueModelNMPC", "casadi_dynamics", "equilibrium_input"]

#: IPOPT's options for every solve. Each solve starts from the previous solution shifted by
#: one move, primal and dual, and IPOPT keeps that start (warm-start pushes 1e-6, not 1e-3;
#: initial barrier 1e-4, not 0.1): on C3 that halves the median iterations per solve.
#: ``max_iter``: C3's friction ``f_c sgn(x4)`` jumps at x4 = 0, where its loops come to rest,
#: and there IPOPT cycles between two iterates without converging (a fifth of the solves of a
#: 5 s run); at IPOPT's default of 3000 iterations one such solve took up to 24 s. The input
#: applied is the last iterate's either way (docs/mpc_notes.md, the C3 section).
IPOPT_OPTIONS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-8,
    "max_iter": 200,
    "mu_init": 1e-4,
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-6,
    "warm_start_bound_frac": 1e-6,
    "warm_start_slack_bound_push": 1e-6,
    "warm_start_slack_bound_frac": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
}


def _c1(system: C1) -> Callable[[Any, Any], Any]:
    def f(x: Any, u: Any) -> Any:
        import casadi as ca

        x1, x2 = x[0], x[1]
        return ca.vertcat(
            x2 + system.d1 * x1**3 + system.d2 * x1, u[0] + system.d3 * x1 * ca.sin(x2)
        )

    return f


def _c3(system: C3) -> Callable[[Any, Any], Any]:
    """C3 as printed, ``sgn`` included (CasADi's ``sign``: IPOPT sees its zero slope)."""

    def f(x: Any, u: Any) -> Any:
        import casadi as ca

        d, w = x[0] - x[2], x[3]
        tau_s = system.k1 * d + system.k2 * ca.sign(d) * d**2 + system.k3 * d**3
        tau_f = (
            system.f_v * w
            + system.f_c * ca.sign(w)
            + (system.f_s - system.f_v) * ca.exp(-((w / system.w_s) ** 2))
        )
        mgl = system.mass * system.gravity * system.length
        return ca.vertcat(
            x[1],
            -mgl / system.inertia_link * ca.sin(x[0]) - tau_s / system.inertia_link,
            x[3],
            (tau_s + u[0] - tau_f) / system.inertia_motor,
        )

    return f


def _arm(system: TwoLinkArm) -> Callable[[Any, Any], Any]:
    """``q'' = M(q)^-1 (tau - C(q, q') q' - g(q) - F q')``, as :class:`TwoLinkArm`."""
    a, b, d = system._inertia_constants()

    def f(x: Any, u: Any) -> Any:
        import casadi as ca

        q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
        h, g0 = b * ca.sin(q2), system.gravity
        g12 = system.m2 * system.lc2 * g0 * ca.cos(q1 + q2)
        g1 = (system.m1 * system.lc1 + system.m2 * system.l1) * g0 * ca.cos(q1) + g12
        r1 = u[0] - (-h * (2 * w1 * w2 + w2 * w2) + g1 + system.b1 * w1)
        r2 = u[1] - (h * w1 * w1 + g12 + system.b2 * w2)
        m11, m12 = a + 2 * b * ca.cos(q2), d + b * ca.cos(q2)
        det = m11 * d - m12 * m12
        return ca.vertcat(w1, w2, (d * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det)

    return f


_MODELS: dict[type, Callable[[Any], Callable[[Any, Any], Any]]] = {
    C1: _c1,
    C3: _c3,
    TwoLinkArm: _arm,
}


def casadi_dynamics(system: Any) -> Callable[[Any, Any], Any]:
    """``x' = f(x) + g(x) u`` of a built-in system as CasADi expressions, ``(x, u) -> x'``."""
    for kind, build in _MODELS.items():
        if isinstance(system, kind):
            return build(system)
    raise ControlError(
        f"no CasADi model of the system {getattr(system, 'name', type(system).__name__)!r} "
        f"for the nonlinear MPC (known: {', '.join(k.name for k in _MODELS)})"
    )


def _casadi() -> Any:
    try:
        import casadi
    except ImportError:
        raise ControlError("the nonlinear MPC needs CasADi: pip install casadi") from None
    return casadi


class TrueModelNMPC:
    """The true system's nonlinear MPC as a controller: ``reset(batch)``, ``u = ctrl(x)`` every
    :attr:`dt` (held between moves), :attr:`solve_seconds` (IPOPT's wall time per solve),
    :attr:`iterations` (IPOPT's per solve) and :attr:`failures` (solves IPOPT did not finish
    as optimal; their input is still applied, clipped to the limits).

    Args:
        system: a built-in system with a CasADi model (:func:`casadi_dynamics`), ``m`` inputs.
        dt: the sample period, s; period: samples per move; moves: ``N``.
        Q, R: ``(n, n)`` and ``(m, m)`` weights; u_limits: ``(lo, hi)``, numbers or ``(m,)``.
        x_lo, x_hi: ``(n,)`` state limits (``+-inf`` where none); x_eq: ``(n,)``.
        rk4_step: the prediction's RK4 step, s, at most (a move is split evenly); 10 ms
            keeps a move of C1 within 1e-6 of the plant simulation while a 20-move problem
            solves in tens of milliseconds (one RK4 step per 1 ms sample took ~1 s).
        ipopt_options: IPOPT options over :data:`IPOPT_OPTIONS` (names without ``ipopt.``).
    """

    def __init__(
        self,
        system: Any,
        dt: float,
        period: int,
        moves: int,
        Q: np.ndarray,  # noqa: N803
        R: np.ndarray,  # noqa: N803
        u_limits: tuple[float, float],
        x_lo: np.ndarray,
        x_hi: np.ndarray,
        x_eq: np.ndarray,
        rk4_step: float = 0.01,
        ipopt_options: dict[str, Any] | None = None,
    ) -> None:
        ca = _casadi()
        options = {**IPOPT_OPTIONS, **(ipopt_options or {})}
        self._options = {f"ipopt.{k}": v for k, v in options.items()}
        self.dt, self.period, self.moves, self.n = float(dt), int(period), int(moves), system.n
        self.m = int(getattr(system, "m", 1))
        self.u_lo, self.u_hi = (
            np.broadcast_to(np.asarray(v, np.float64), (self.m,)).copy() for v in u_limits
        )
        self.x_eq, self.u_eq = np.asarray(x_eq, np.float64), equilibrium_input(system, x_eq)
        f = casadi_dynamics(system)
        xs, us = ca.SX.sym("x", self.n), ca.SX.sym("u", self.m)
        rhs = ca.Function("f", [xs, us], [f(xs, us)])
        xk, steps = xs, max(1, math.ceil(self.period * dt / rk4_step - 1e-9))
        h = self.period * dt / steps
        for _ in range(steps):
            k1 = rhs(xk, us)
            k2 = rhs(xk + h / 2 * k1, us)
            k3 = rhs(xk + h / 2 * k2, us)
            k4 = rhs(xk + h * k3, us)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        move = ca.Function("F", [xs, us], [xk])
        terminal = self._terminal(ca, rhs, np.asarray(Q), np.asarray(R))
        self._solver, self._bounds = self._nlp(
            ca, move, np.asarray(Q), np.asarray(R), terminal, np.asarray(x_lo), np.asarray(x_hi)
        )
        self.reset(None)

    def _terminal(self, ca: Any, rhs: Any, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Riccati ``P`` of the plant's ZOH linearisation at ``(x_eq, u_eq)`` over one move."""
        xs, us = ca.SX.sym("x", self.n), ca.SX.sym("u", self.m)
        jac = ca.Function(
            "J", [xs, us], [ca.jacobian(rhs(xs, us), xs), ca.jacobian(rhs(xs, us), us)]
        )
        a_c, b_c = (np.asarray(m, dtype=np.float64) for m in jac(self.x_eq, self.u_eq))
        aug = np.zeros((self.n + self.m, self.n + self.m))
        aug[: self.n, : self.n], aug[: self.n, self.n :] = a_c, b_c
        e = scipy.linalg.expm(aug * self.dt * self.period)
        return scipy.linalg.solve_discrete_are(e[: self.n, : self.n], e[: self.n, self.n :], q, r)

    def _nlp(self, ca, move, q, r, p_term, x_lo, x_hi):  # type: ignore[no-untyped-def]
        n, big_n = self.n, self.moves
        x = [ca.SX.sym(f"x{k}", n) for k in range(big_n + 1)]
        u = [ca.SX.sym(f"u{k}", self.m) for k in range(big_n)]
        x0 = ca.SX.sym("x0", n)
        cost, cons = 0, [x[0] - x0]
        for k in range(big_n):
            dx, du = x[k] - self.x_eq, u[k] - self.u_eq
            cost += ca.mtimes([dx.T, q, dx]) + ca.mtimes([du.T, r, du])
            cons.append(x[k + 1] - move(x[k], u[k]))
        dx = x[big_n] - self.x_eq
        cost += ca.mtimes([dx.T, p_term, dx])
        nlp = {"x": ca.vertcat(*x, *u), "p": x0, "f": cost, "g": ca.vertcat(*cons)}
        opts = {"print_time": 0, **self._options}
        solver = ca.nlpsol("nmpc", "ipopt", nlp, opts)
        lo_x = np.concatenate([np.full(n, -np.inf)] + [x_lo] * big_n)
        hi_x = np.concatenate([np.full(n, np.inf)] + [x_hi] * big_n)
        lbw = np.concatenate([lo_x, np.tile(self.u_lo, big_n)])
        ubw = np.concatenate([hi_x, np.tile(self.u_hi, big_n)])
        return solver, (lbw, ubw, np.zeros((big_n + 1) * n))

    def reset(self, batch: int | None = None) -> None:
        """Forget every loop (warm starts, held inputs, the clock)."""
        self._k, self._warm, self._u = 0, None, None
        self.solve_seconds: list[float] = []
        self.iterations: list[int] = []
        self.failures = 0

    def __call__(self, x: Any) -> np.ndarray:
        """The input ``(batch,)`` (``(batch, m)`` for several) for states ``x`` ``(batch, n)``."""
        xa = np.asarray(torch.as_tensor(x).detach().cpu().to(torch.float64))
        if self._warm is None:
            self._warm = [None] * len(xa)
            self._u = np.zeros((len(xa), self.m))
        if self._k % self.period == 0:
            for i in range(len(xa)):
                self._u[i] = self._solve(i, xa[i])
        self._k += 1
        return self._u.copy() if self.m > 1 else self._u[:, 0].copy()

    def _shift(self, w: np.ndarray) -> np.ndarray:
        """A vector laid out as the decision variables (``x_0..x_N``, then ``u_0..u_N-1``)
        shifted by one move, the last state and input repeated."""
        split = (self.moves + 1) * self.n
        return np.concatenate([_shift_blocks(w[:split], self.n), _shift_blocks(w[split:], self.m)])

    def _solve(self, i: int, x0: np.ndarray) -> np.ndarray:
        lbw, ubw, zeros = self._bounds
        n, big_n = self.n, self.moves
        warm = self._warm[i]
        if warm is None:
            w0 = np.concatenate([np.tile(x0, big_n + 1), np.tile(self.u_eq, big_n)])
            args: dict[str, Any] = {"x0": w0}
        else:
            args = warm
        start = time.perf_counter()
        sol = self._solver(p=x0, lbx=lbw, ubx=ubw, lbg=zeros, ubg=zeros, **args)
        self.solve_seconds.append(time.perf_counter() - start)
        stats = self._solver.stats()
        self.iterations.append(int(stats.get("iter_count", 0)))
        if not stats.get("success", False):
            self.failures += 1
        w = np.asarray(sol["x"]).reshape(-1)
        us = w[(big_n + 1) * n :].reshape(big_n, self.m)
        self._warm[i] = {
            "x0": self._shift(w),
            "lam_x0": self._shift(np.asarray(sol["lam_x"]).reshape(-1)),
            "lam_g0": _shift_blocks(np.asarray(sol["lam_g"]).reshape(-1), n),
        }
        u = np.where(np.isfinite(us[0]), us[0], 0.0)
        return np.minimum(np.maximum(u, self.u_lo), self.u_hi)


def _shift_blocks(v: np.ndarray, size: int) -> np.ndarray:
    """``v`` of blocks of ``size`` moved one block earlier, the last block repeated."""
    blocks = v.reshape(-1, size)
    return np.concatenate([blocks[1:], blocks[-1:]]).reshape(-1)


def equilibrium_input(system: Any, x_eq: Any) -> np.ndarray:
    """The input ``(m,)`` holding ``x_eq`` still: least squares of ``f(x_eq) + G(x_eq) u =
    0``."""
    x = torch.as_tensor(np.asarray(x_eq, np.float64))[None]
    f, g = system.f(x)[0].numpy(), system.G(x)[0].numpy().reshape(system.n, -1)
    return np.linalg.lstsq(g, -f, rcond=None)[0]
