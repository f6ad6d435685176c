"""The MPC step through a learned linearisation, in numpy: shared by the torch controller
(:class:`~flinn.feedback.mpc.MPCController`) and the numpy runtime
(:mod:`flinn.export.numpy_mpc`).

Through ``z = phi(x)``, ``u = alpha(x) + beta(x) v`` the plant is ``z[k+1] = A z[k] + B v[k]``.
Every ``p`` samples (the move period ``p dt``) one condensed QP over ``N`` moves of ``v``,
held for ``p`` samples each (the lifted pair ``A^p``, ``sum_i A^i B``), is solved:

* **cost** ``sum_k |x_k - x_s|_Q^2 + |u_k - u_s|_R^2 + |z_N - z_s|_P^2`` in the plant's
  units, with ``x_k ~ xbar_k + J(xbar_k)^-1 (z_k - zbar_k)`` and ``u_k ~ alpha(xbar_k) +
  beta(xbar_k) v_k + D_k (x_k - xbar_k)`` on the predicted states ``xbar_k =
  phi^-1(zbar_k)`` of the previous solution, shifted one move (a real-time iteration: one
  Gauss-Newton QP per move); ``D_k = d(alpha + beta vbar_k) / dx`` at ``xbar_k`` by central
  differences (``input_model="tangent"``), or 0 (``"frozen"``); ``P`` solves the Riccati
  equation of the lifted pair with the same weights at ``x_eq`` (``u - u_eq ~ beta dv +
  D dx`` there), so away from every limit the first move is the LQR law's;
* **input limits** ``lo <= u_k <= hi`` on the same ``u_k``: exact at the first move
  (``x_0`` is measured), linearised on ``xbar_k`` along the horizon;
* **state limits** on the same linearised ``x_k``, hard, at ``k = 1..N``;
* **offset-free**: a disturbance ``d`` in ``z[k+1] = A z + B v + d`` is estimated from the
  one-step prediction error (first-order filter of time constant ``tau``; by default only
  its least-squares part in the range of ``B``, an input disturbance), and the target
  ``(z_s, v_s)`` is the model's steady state under ``d`` whose outputs sit on ``x_eq``'s
  (one Newton step per move on ``y(phi^-1(z_s)) = y_eq``). At rest the prediction error is
  the estimate, and the outputs are on their targets whatever the model error.

The lifted state may be longer than ``x`` (a Koopman model: ``z = psi(x)``, ``x`` read
back linearly): maps with a ``readout_jacobian`` (``d x / d z``, ``(B, n_x, n_z)``) give it
directly, others through ``J^-1``; a known affine term ``c`` (``z[k+1] = A z + B v + c``)
and a given :class:`LQRDesign` (terminal weight and fallback gains) fit such a model.

A failed or infeasible QP falls back, until the next successful solve, to the saturated LQR
law at ``dt`` (the linearizing controller with ``lqr=(Q, R)``, no integrator); a non-finite
input is replaced by 0 clipped to the limits. This module imports only numpy, scipy and
:mod:`flinn.feedback.qp`'s solvers.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
from scipy.linalg import solve_discrete_are

from .qp import QPSolution, QuadraticProgram, solve_qp

__all__ = ["LQRDesign", "LinearizationMaps", "MPCCore", "MPCSettings", "MPCStep"]


class LinearizationMaps(Protocol):
    """A learned linearisation in float64 numpy, batched over the first axis (``n_z = n``
    for a learned linearisation; a lifted model, ``n_z > n``, gives ``readout_jacobian``
    ``(B, n) -> (B, n, n_z)`` instead of an invertible ``jacobian``)."""

    def phi(self, x: np.ndarray) -> np.ndarray:
        """``(B, n) -> (B, n_z)``."""

    def phi_inverse(self, z: np.ndarray) -> np.ndarray:
        """``(B, n_z) -> (B, n)``."""

    def alpha_beta(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(B, n) -> (alpha (B, m), beta (B, m, m))``."""

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d phi / d x``, ``(B, n) -> (B, n, n)``."""


@dataclass(frozen=True)
class MPCSettings:
    """The numbers that define an MPC, JSON-ready through :meth:`to_dict`.

    Attributes:
        dt: the model's sampling period, s. period: samples per move ``p``. moves: ``N``.
        Q: ``(n, n)`` weight on ``x - x_s``; R: ``(m, m)`` weight on ``u - u_s``.
        u_lo, u_hi: ``(m,)`` input limits. x_lo, x_hi: ``(n,)`` state limits (``+-inf``).
        x_eq: ``(n,)`` target; outputs: the ``m`` state indices held offset-free.
        disturbance_time: the estimator's time constant, s (0: dead-beat, inf: off).
        solver: one of :data:`flinn.feedback.qp.QP_SOLVERS`.
        disturbance: ``"input"`` (``d = B d_v``, the one-step error's least-squares part in
            the range of ``B``) or ``"state"`` (all of it, ``n`` components).
        hold: between solves, hold ``"u"`` (the plant input) or ``"v"`` (the move the
            lifted prediction holds: ``u = sat(alpha(x) + beta(x) v)`` every sample).
        input_model: ``"tangent"`` or ``"frozen"``, see the module docstring.
    """

    dt: float
    period: int
    moves: int
    Q: np.ndarray
    R: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    x_lo: np.ndarray
    x_hi: np.ndarray
    x_eq: np.ndarray
    outputs: tuple[int, ...]
    disturbance_time: float
    solver: str
    hold: str = "u"  # an export written before the hold was recorded held u
    disturbance: str = "input"
    input_model: str = "frozen"  # an export written before it was recorded froze alpha, beta

    def to_dict(self) -> dict[str, Any]:
        """Arrays as lists, infinite limits and time constants as None."""
        out: dict[str, Any] = {}
        for key, value in asdict(self).items():
            if isinstance(value, np.ndarray):
                out[key] = [None if not math.isfinite(v) else float(v) for v in value.reshape(-1)]
                if value.ndim == 2:
                    out[key] = value.tolist()
            elif isinstance(value, float) and not math.isfinite(value):
                out[key] = None
            else:
                out[key] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MPCSettings:
        """Inverse of :meth:`to_dict`."""
        arrays = {}
        for key in ("Q", "R", "x_eq"):
            arrays[key] = np.asarray(data[key], dtype=np.float64)
        for key, fill in (("u_lo", -np.inf), ("u_hi", np.inf), ("x_lo", -np.inf), ("x_hi", np.inf)):
            arrays[key] = np.array([fill if v is None else v for v in data[key]], dtype=np.float64)
        tau = data["disturbance_time"]
        return cls(
            dt=float(data["dt"]),
            period=int(data["period"]),
            moves=int(data["moves"]),
            outputs=tuple(int(i) for i in data["outputs"]),
            disturbance_time=math.inf if tau is None else float(tau),
            solver=str(data["solver"]),
            hold=str(data.get("hold", "u")),
            disturbance=str(data.get("disturbance", "input")),
            input_model=str(data.get("input_model", "frozen")),
            **arrays,
        )


@dataclass(frozen=True)
class MPCStep:
    """One call of :meth:`MPCCore.step` for ``B`` loops.

    Attributes:
        u: ``(B, m)`` the input to hold until the next sample.
        solved: True when this sample re-solved the QP.
        fallback: ``(B,)`` the loop runs the saturated linear law (its last QP failed).
        solve_seconds: ``(B,)`` wall time of each QP solve, s (NaN without a solve).
        solve_cpu_seconds: ``(B,)`` the same in CPU time of the calling thread.
        status: the solver's word per loop ("" without a solve).
    """

    u: np.ndarray
    solved: bool
    fallback: np.ndarray
    solve_seconds: np.ndarray
    solve_cpu_seconds: np.ndarray
    status: tuple[str, ...]


@dataclass(frozen=True)
class LQRDesign:
    """The LQR parts of an MPC in lifted coordinates: ``P`` ``(n_z, n_z)`` the terminal
    weight over one move, ``K_move`` ``(m, n_z)`` the move law of the first guess, ``K``
    ``(m, n_z)`` the fallback's gain at ``dt`` (``v = v_eq + K (z - z_eq)``)."""

    P: np.ndarray
    K_move: np.ndarray
    K: np.ndarray


def _lqr(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray | None = None
) -> tuple[np.ndarray, ...]:
    """``(P, K)`` of the discrete LQR in flinn's sign (``v = K z``), with the cross weight
    ``s`` ``(n, m)`` of a stage cost ``z'q z + 2 z's v + v'r v`` (default none)."""
    s = np.zeros(b.shape) if s is None else s
    p = solve_discrete_are(a, b, q, r, s=s)
    k = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a + s.T)
    return 0.5 * (p + p.T), k


class MPCCore:
    """The MPC law for ``B`` parallel loops; see the module docstring.

    Args:
        maps: the learned maps in numpy (:class:`LinearizationMaps`).
        A, B: the learned pair at ``dt``, ``(n_z, n_z)`` and ``(n_z, m)``.
        settings: :class:`MPCSettings`.
        offset: ``c`` ``(n_z,)``, the known affine term of the lifted model (default 0).
        design: the :class:`LQRDesign` (default: the Riccati equation of the lifted pair
            with ``Q``, ``R`` mapped through ``d x / d z`` and ``beta`` at ``x_eq``).
    """

    def __init__(
        self,
        maps: LinearizationMaps,
        A: np.ndarray,  # noqa: N803
        B: np.ndarray,  # noqa: N803
        settings: MPCSettings,
        offset: np.ndarray | None = None,
        design: LQRDesign | None = None,
    ) -> None:
        self.maps, self.s = maps, settings
        a, b = np.asarray(A, np.float64), np.asarray(B, np.float64).reshape(A.shape[0], -1)
        self.n, self.m = b.shape
        self.nx = settings.Q.shape[0]
        self._a, self._b = a, b
        self._c = np.zeros(self.n) if offset is None else np.asarray(offset, np.float64)
        p, big_n, n = settings.period, settings.moves, self.n
        powers = [np.eye(n)]
        for _ in range(p):
            powers.append(a @ powers[-1])
        self._g = sum(powers[:p])  # sum_{i<p} A^i: a per-sample disturbance over one move
        self._ap, self._bp = powers[p], self._g @ b
        self._lam = (
            1.0 - math.exp(-settings.dt / settings.disturbance_time)
            if (settings.disturbance_time > 0)
            else 1.0
        )

        x_eq = settings.x_eq[None]
        self.z_eq = maps.phi(x_eq)[0]
        j_inv = self._readout(x_eq)[0]
        self.v_eq = np.linalg.pinv(b) @ (self.z_eq - a @ self.z_eq - self._c)
        if design is None:
            design = self._design(j_inv)
        self._p_term, self._k_move, self.K = design.P, design.K_move, design.K
        self._b_proj = b @ np.linalg.pinv(b)  # onto the range of B
        self._prediction_matrices(big_n)
        self._check_target(j_inv)
        self.reset(None)

    def _design(self, j_inv: np.ndarray) -> LQRDesign:
        """The Riccati design of the lifted pair with ``Q``, ``R`` at ``x_eq``: ``u - u_eq ~
        beta dv`` (frozen) or ``~ beta dv + D J^-1 dz`` (tangent: ``D = d(alpha + beta v_eq)
        / dx``, a cross weight)."""
        s, x_eq = self.s, self.s.x_eq[None]
        _, beta = self.maps.alpha_beta(x_eq)
        q_z = j_inv.T @ s.Q @ j_inv
        r_v = beta[0].T @ s.R @ beta[0]
        cross = None
        if s.input_model == "tangent":
            d_z = self._input_tangents(x_eq[:, None], self.v_eq[None, None])[0, 0] @ j_inv
            q_z, cross = q_z + d_z.T @ s.R @ d_z, d_z.T @ s.R @ beta[0]
        q_z = 0.5 * (q_z + q_z.T)
        p_term, k_move = _lqr(self._ap, self._bp, q_z, r_v, cross)
        _, k_dt = _lqr(self._a, self._b, q_z, r_v, cross)  # the fallback's gain at dt
        return LQRDesign(p_term, k_move, k_dt)

    def _input_tangents(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``d(alpha(x) + beta(x) v) / dx`` ``(B, K, m, n_x)`` at states ``x`` ``(B, K, n_x)``
        for moves ``v`` ``(B, K, m)``, by central differences (any maps, torch or numpy)."""
        batch, count, nx = x.shape
        pts = x.reshape(-1, nx)
        step = 1e-4 * (1.0 + np.abs(pts))  # (P, n_x)
        shift = step[:, :, None] * np.eye(nx)  # (P, n_x, n_x): row j moves state j
        both = np.concatenate([pts[:, None] + shift, pts[:, None] - shift]).reshape(-1, nx)
        alpha, beta = self.maps.alpha_beta(both)
        moves = np.tile(np.repeat(v.reshape(-1, self.m), nx, axis=0), (2, 1))
        u = (alpha + (beta @ moves[..., None])[..., 0]).reshape(2, -1, nx, self.m)
        slope = (u[0] - u[1]) / (2.0 * step[..., None])  # (P, n_x, m)
        return slope.transpose(0, 2, 1).reshape(batch, count, self.m, nx)

    def _readout(self, x: np.ndarray) -> np.ndarray:
        """``d x / d z`` at states ``x`` ``(B, n)``: ``(B, n, n_z)``."""
        readout = getattr(self.maps, "readout_jacobian", None)
        return readout(x) if readout is not None else np.linalg.inv(self.maps.jacobian(x))

    def _affine(self) -> np.ndarray:
        """The estimate plus the known term, ``d + c`` ``(B, n_z)``."""
        return self._d + self._c

    # -- constant structure -----------------------------------------------------------------

    def _prediction_matrices(self, big_n: int) -> None:
        """``Z = Phi z0 + Gamma V + Lam d_p`` with ``Z = (z_1..z_N)``, ``V = (v_0..v_{N-1})``."""
        n, m, ap, bp = self.n, self.m, self._ap, self._bp
        phi = np.zeros((big_n, n, n))
        gamma = np.zeros((big_n, n, big_n, m))
        lam = np.zeros((big_n, n, n))
        power, acc = np.eye(n), np.zeros((n, n))
        apk = [np.eye(n)]
        for _ in range(big_n):
            apk.append(ap @ apk[-1])
        for k in range(big_n):
            acc = acc + power
            power = ap @ power
            phi[k], lam[k] = power, acc
            for j in range(k + 1):
                gamma[k, :, j] = apk[k - j] @ bp
        self._phi_m, self._lam_m = phi, lam
        self._gamma = gamma.reshape(big_n, n, big_n * m)

    def _check_target(self, j_inv: np.ndarray) -> None:
        """Refuse a model whose steady states cannot put every output on its target."""
        mat = self._target_matrix(j_inv[list(self.s.outputs)])
        if np.linalg.cond(mat) > 1e12:
            raise np.linalg.LinAlgError(
                "the learned (A, B) has a zero at z = 1 for these outputs: no steady input "
                "moves them, so no steady state puts them on x_eq"
            )

    def _target_matrix(self, c: np.ndarray) -> np.ndarray:
        n, m = self.n, self.m
        top = np.hstack([np.eye(n) - self._a, -self._b])
        return np.vstack([top, np.hstack([c, np.zeros((c.shape[0], m))])])

    # -- state ------------------------------------------------------------------------------

    def reset(self, batch: int | None) -> None:
        """Clear every loop's memory (estimate, previous solution, held input, clock)."""
        self._batch = batch
        self._k = 0
        self._d = self._z_prev = self._v_prev = self._u_hold = None
        self._guess: np.ndarray | None = None  # (B, N, m) shifted previous solution
        self._z_s0: np.ndarray | None = None  # (B, n) where the target is linearised
        self._fallback = None if batch is None else np.zeros(batch, dtype=bool)
        self._dual: list[np.ndarray | None] = []
        self.predicted_x: np.ndarray | None = None

    @property
    def disturbance(self) -> np.ndarray | None:
        """The estimate ``d`` ``(B, n)`` per sample, in z units (None before a call)."""
        return None if self._d is None else self._d.copy()

    def _start(self, batch: int) -> None:
        n, m = self.n, self.m
        self._batch = batch
        self._d = np.zeros((batch, n))
        self._u_hold = np.zeros((batch, m))
        self._v_hold = np.zeros((batch, m))
        self._z_s0 = np.broadcast_to(self.z_eq, (batch, n)).copy()
        self._fallback = np.zeros(batch, dtype=bool)
        self._dual = [None] * batch

    # -- the step ---------------------------------------------------------------------------

    def step(self, x: np.ndarray) -> MPCStep:
        """The inputs ``(B, m)`` for finite states ``x`` ``(B, n)`` sampled now."""
        batch = x.shape[0]
        if self._d is None:
            self._start(batch)
        elif batch != self._batch:
            raise ValueError(
                f"the MPC holds {self._batch} loops but x has {batch} rows: call reset({batch})"
            )
        z = self.maps.phi(x)
        alpha, beta = self.maps.alpha_beta(x)
        if self._z_prev is not None:
            resid = z - self._z_prev @ self._a.T - self._v_prev @ self._b.T - self._c
            if self.s.disturbance == "input":
                resid = resid @ self._b_proj.T
            self._d = self._d + self._lam * (resid - self._d)
        solved = self._k % self.s.period == 0
        seconds = cpu = np.full(batch, np.nan)
        status = ("",) * batch
        if solved:
            seconds, cpu, status = self._solve(x, z, alpha, beta)
        held = self._u_hold
        if self.s.hold == "v" and not solved:
            u_v = alpha + (beta @ self._v_hold[..., None])[..., 0]
            held = np.minimum(np.maximum(u_v, self.s.u_lo), self.s.u_hi)
        u = np.where(self._fallback[:, None], self._fallback_law(z, alpha, beta), held)
        bad = ~np.isfinite(u).all(axis=1)
        u[bad] = np.minimum(np.maximum(0.0, self.s.u_lo), self.s.u_hi)
        self._z_prev = z
        self._v_prev = np.linalg.solve(beta, (u - alpha)[..., None])[..., 0]
        self._k += 1
        return MPCStep(u, solved, self._fallback.copy(), seconds, cpu, status)

    def _fallback_law(self, z: np.ndarray, alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """``sat(alpha + beta (v_eq + K (z - z_eq)))`` ``(B, m)``."""
        v = self.v_eq + (z - self.z_eq) @ self.K.T
        u = alpha + (beta @ v[..., None])[..., 0]
        return np.minimum(np.maximum(u, self.s.u_lo), self.s.u_hi)

    def _solve(self, x, z, alpha, beta) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:  # type: ignore[no-untyped-def]  # noqa: E501
        """Re-linearise on the shifted previous solution, solve one QP per loop."""
        programs, z_s = self._programs(x, z, alpha, beta)
        seconds, cpu = np.full(len(z), np.nan), np.full(len(z), np.nan)
        status = []
        predicted = np.full((len(z), self.s.moves, self.nx), np.nan)
        for i, (qp, mx, gx) in enumerate(programs):
            sol = solve_qp(qp, self.s.solver, self._guess[i].reshape(-1), self._dual[i])
            seconds[i], cpu[i] = sol.seconds, sol.cpu_seconds
            status.append(sol.status)
            self._accept(i, sol, alpha[i], beta[i], z_s[i])
            if sol.ok:
                predicted[i] = (mx @ sol.x + gx).reshape(self.s.moves, self.nx)
        self.predicted_x = predicted
        return seconds, cpu, tuple(status)

    def _programs(self, x, z, alpha, beta) -> tuple[list[tuple[Any, ...]], np.ndarray]:  # type: ignore[no-untyped-def]  # noqa: E501
        """Each loop's ``(QP, Mx, gx)`` on the predicted states of its moves ``self._guess``
        (the LQR rollout where there are none), and the targets ``z_s`` ``(B, n_z)``."""
        big_n, n, m, nx = self.s.moves, self.n, self.m, self.nx
        d_p = self._affine() @ self._g.T
        if self._guess is None:
            self._guess = self._lqr_guess(z, d_p)
        lost = np.isnan(self._guess).any(axis=(1, 2))  # after a failed solve
        if lost.any():
            self._guess[lost] = self._lqr_guess(z, d_p)[lost]
        h = np.einsum("kij,bj->bki", self._phi_m, z) + np.einsum("kij,bj->bki", self._lam_m, d_p)
        z_bar = h + np.einsum("kil,bl->bki", self._gamma, self._guess.reshape(len(z), -1))
        points = np.concatenate([z_bar, self._z_s0[:, None]], axis=1)  # (B, N+1, n)
        x_bar = self.maps.phi_inverse(points.reshape(-1, n)).reshape(len(z), big_n + 1, nx)
        j_inv = self._readout(x_bar.reshape(-1, nx)).reshape(len(z), big_n + 1, nx, n)
        ab_x = np.concatenate([x_bar[:, : big_n - 1], x_bar[:, big_n:]], axis=1)
        a_bar, b_bar = self.maps.alpha_beta(ab_x.reshape(-1, nx))
        a_bar = np.concatenate([alpha[:, None], a_bar.reshape(len(z), big_n, m)], axis=1)
        b_bar = np.concatenate([beta[:, None], b_bar.reshape(len(z), big_n, m, m)], axis=1)
        x_s, u_s, z_s = self._target(x_bar[:, -1], j_inv[:, -1], a_bar[:, -1], b_bar[:, -1])
        d_bar = np.zeros((len(z), big_n, m, nx))  # d u_k / d x_k; x_0 is measured
        if self.s.input_model == "tangent" and big_n > 1:
            d_bar[:, 1:] = self._input_tangents(x_bar[:, : big_n - 1], self._guess[:, 1:])
        programs = [
            self._program(
                h[i],
                z_bar[i],
                x_bar[i, :big_n],
                j_inv[i, :big_n],
                a_bar[i, :big_n],
                b_bar[i, :big_n],
                d_bar[i],
                x_s[i],
                u_s[i],
                z_s[i],
            )  # fmt: skip
            for i in range(len(z))
        ]
        return programs, z_s

    def _accept(self, i: int, sol: QPSolution, alpha, beta, z_s) -> None:  # type: ignore[no-untyped-def]  # noqa: E501
        """Hold the first move of a good solution and shift it; else fall back."""
        if not sol.ok:
            self._fallback[i] = True
            self._guess[i] = np.nan
            self._dual[i] = None
            return
        moves = sol.x.reshape(self.s.moves, self.m)
        u = alpha + beta @ moves[0]
        self._u_hold[i] = np.minimum(np.maximum(u, self.s.u_lo), self.s.u_hi)  # solver tolerance
        self._v_hold[i] = moves[0]
        self._guess[i] = np.concatenate([moves[1:], moves[-1:]], axis=0)
        self._dual[i] = sol.dual
        self._z_s0[i] = z_s
        self._fallback[i] = False

    def _lqr_guess(self, z: np.ndarray, d_p: np.ndarray) -> np.ndarray:
        """First-call moves: the lifted LQR law's rollout to the target at ``x_eq``."""
        c = self._readout(self.s.x_eq[None])[0][list(self.s.outputs)]
        rhs = np.hstack([self._affine(), np.tile(c @ self.z_eq, (len(z), 1))])
        sol = np.linalg.solve(self._target_matrix(c), rhs.T).T
        z_s, v_s = sol[:, : self.n], sol[:, self.n :]
        moves = np.zeros((len(z), self.s.moves, self.m))
        zk = z.copy()
        for k in range(self.s.moves):
            moves[:, k] = v_s + (zk - z_s) @ self._k_move.T
            zk = zk @ self._ap.T + moves[:, k] @ self._bp.T + d_p
        return moves

    def _target(self, x_s0, j_inv_s0, a_s0, b_s0) -> tuple[np.ndarray, ...]:  # type: ignore[no-untyped-def]  # noqa: E501
        """One Newton step on the target: ``(I - A) z_s - B v_s = d``, ``y(z_s) = y_eq``."""
        out = list(self.s.outputs)
        x_s, u_s = np.empty_like(x_s0), np.empty_like(a_s0)
        z_s = np.empty((len(x_s0), self.n))
        affine = self._affine()
        for i in range(len(x_s0)):
            c = j_inv_s0[i][out]
            rhs = np.concatenate([affine[i], c @ self._z_s0[i] + self.s.x_eq[out] - x_s0[i, out]])
            sol = np.linalg.lstsq(self._target_matrix(c), rhs, rcond=None)[0]
            z_s[i], v_s = sol[: self.n], sol[self.n :]
            x_s[i] = x_s0[i] + j_inv_s0[i] @ (z_s[i] - self._z_s0[i])
            u_s[i] = a_s0[i] + b_s0[i] @ v_s
        return x_s, u_s, z_s

    def _program(self, h, z_bar, x_bar, j_inv, a_bar, b_bar, d_bar, x_s, u_s, z_s):  # type: ignore[no-untyped-def]  # noqa: E501
        """The condensed QP of one loop, and the linearised states ``x = Mx V + gx``."""
        s, big_n, m = self.s, self.s.moves, self.m
        gamma = self._gamma  # (N, n, N m)
        # Linearised x_k, k = 1..N: J_k^-1 (z_k - zbar_k) + xbar_k; x_bar[k] is xbar_{k+1}.
        mx = np.einsum("kij,kjl->kil", j_inv, gamma)
        gx = np.einsum("kij,kj->ki", j_inv, h - z_bar) + x_bar
        qm = np.einsum("ij,kjl->kil", s.Q, mx[:-1])
        hess = np.einsum("kil,kir->lr", mx[:-1], qm)
        grad = np.einsum("kil,ki->l", qm, gx[:-1] - x_s)
        pg = self._p_term @ gamma[-1]
        hess += gamma[-1].T @ pg
        grad += pg.T @ (h[-1] - z_s)
        # Linearised u_k = Mu_k V + cu_k: beta_k v_k, plus d_bar_k (x_k - xbar_k) (tangent).
        mu = np.zeros((big_n, m, big_n * m))
        for k in range(big_n):
            mu[k, :, k * m : (k + 1) * m] = b_bar[k]
        mu[1:] += np.einsum("kij,kjl->kil", d_bar[1:], mx[:-1])
        # x_k - xbar_k at V = 0, k = 1..N-1 (k = 0: x_0 is measured)
        off = np.concatenate([np.zeros_like(x_bar[:1]), gx[:-1] - x_bar[:-1]])
        cu = a_bar + np.einsum("kij,kj->ki", d_bar, off)
        ru = np.einsum("ij,kjl->kil", s.R, mu)  # (N, m, N m)
        hess += np.einsum("kil,kir->lr", mu, ru)
        grad += np.einsum("kil,ki->l", ru, cu - u_s)
        hess = 0.5 * (hess + hess.T)
        lb, ub, rows, lower, upper = self._input_limits(mu, cu, d_bar.any())
        limited = np.isfinite(s.x_lo) | np.isfinite(s.x_hi)
        if limited.any():
            rows.append(mx[:, limited].reshape(-1, big_n * m))
            lower.append((s.x_lo[limited] - gx[:, limited]).reshape(-1))
            upper.append((s.x_hi[limited] - gx[:, limited]).reshape(-1))
        qp = QuadraticProgram(
            H=hess,
            f=grad,
            lb=lb,
            ub=ub,
            C=np.concatenate(rows, axis=0) if rows else np.zeros((0, big_n * m)),
            lower=np.concatenate(lower) if lower else np.zeros(0),
            upper=np.concatenate(upper) if upper else np.zeros(0),
        )
        return qp, mx.reshape(big_n * self.nx, -1), gx.reshape(-1)

    def _input_limits(self, mu, cu, coupled) -> tuple:  # type: ignore[no-untyped-def]
        """``lo <= Mu_k V + cu_k <= hi``: simple bounds on ``v`` for one input whose ``u_k``
        depends on ``v_k`` alone (not ``coupled``), general rows otherwise."""
        s, big_n, m = self.s, self.s.moves, self.m
        if m == 1 and not coupled:
            b = np.diagonal(mu[:, 0])
            lo = (s.u_lo[0] - cu[:, 0]) / b
            hi = (s.u_hi[0] - cu[:, 0]) / b
            return np.minimum(lo, hi), np.maximum(lo, hi), [], [], []
        free = np.full(big_n * m, np.inf)
        lower = (s.u_lo - cu).reshape(-1)
        upper = (s.u_hi - cu).reshape(-1)
        return -free, free, [mu.reshape(big_n * m, -1)], [lower], [upper]
