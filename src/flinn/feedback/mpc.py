"""Constrained MPC through a learned linearisation: hard input and state limits, one QP per
move, the saturated linear law as the fallback.

:class:`MPCController` has the contract of :class:`~flinn.feedback.LinearizingController`
(``reset(batch)``, ``u = ctrl(x)`` every ``model.dt``, :attr:`~MPCController.last_flags`);
the law itself is :class:`~flinn.feedback.mpc_core.MPCCore`'s, in numpy, so that the numpy
runtime (:mod:`flinn.export.numpy_mpc`) runs the very same code.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import ControlError
from .design import _as_numpy, _pair
from .learned_maps import LearnedMaps, controlling_model, default_outputs
from .mpc_core import MPCCore, MPCSettings, MPCStep
from .qp import QP_SOLVERS, SolverMissing, _solver_module
from .trust_region import DomainFlags, input_bounds

__all__ = ["MPCController", "MPCFlags", "TorchMaps", "mpc_settings", "state_limits"]


@dataclass(frozen=True)
class MPCFlags(DomainFlags):
    """:class:`~flinn.feedback.DomainFlags` of one MPC call, plus ``fallback`` ``(batch,)``:
    the loop's last QP failed (infeasible limits, a solver failure) and it runs the
    saturated linear law. ``saturated`` means the input sits on a limit."""

    fallback: np.ndarray = None  # type: ignore[assignment]


class TorchMaps(LearnedMaps):
    """A torch model's maps as :class:`~flinn.feedback.mpc_core.LinearizationMaps`: float64
    numpy in and out, ``alpha (B, m)``, ``beta (B, m, m)``, the Jacobian by autograd."""

    def __init__(self, model: Any, dt: float | None = None) -> None:
        self.region = self._bind_model(model, dt)
        self.m = int(getattr(model, "m", 1))

    def phi(self, x: np.ndarray) -> np.ndarray:
        return self._phi(torch.as_tensor(x)).numpy()

    def phi_inverse(self, z: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = self.model.phi_inverse(self._cast(torch.as_tensor(z)))
        return _as_numpy(out)

    def alpha_beta(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        alpha, beta = (t.numpy() for t in self._alpha_beta(torch.as_tensor(x)))
        batch = x.shape[0]
        return alpha.reshape(batch, self.m), beta.reshape(batch, self.m, self.m)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d phi / d x`` ``(B, n, n)``, exact, from one forward and one backward pass: the
        batch is repeated ``n`` times and copy ``i`` differentiates ``phi_i`` (measured 1.6x
        faster than ``n`` backward passes and 6x faster than ``torch.func.jacfwd``)."""
        n = x.shape[1]
        xt = self._cast(torch.as_tensor(x)).detach()
        rep = xt[None].expand(n, -1, -1).reshape(-1, n).clone().requires_grad_(True)
        with torch.enable_grad():
            z = self.model.phi(rep).reshape(n, -1, n)
            (grad,) = torch.autograd.grad(torch.diagonal(z, dim1=0, dim2=2).sum(), rep)
        return _as_numpy(grad.reshape(n, -1, n).permute(1, 0, 2))


def state_limits(x_limits: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(x_lo (n,), x_hi (n,))`` from ``x_limits``: None (no limit), a mapping ``{state index:
    L or (lo, hi)}`` or ``n`` pairs ``(lo, hi)`` (``None`` or ``+-inf`` for no bound)."""
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    if x_limits is None:
        return lo, hi
    items = x_limits.items() if isinstance(x_limits, Mapping) else enumerate(x_limits)
    try:
        pairs = [(i, limit) for i, limit in items]
    except TypeError:
        raise ControlError(f"x_limits must be a mapping or {n} pairs, got {x_limits!r}") from None
    if not isinstance(x_limits, Mapping) and len(pairs) != n:
        raise ControlError(
            f"x_limits must give {n} pairs (lo, hi), one per state, got {len(pairs)}"
        )
    for i, limit in pairs:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < n:
            raise ControlError(f"x_limits: state index must be in 0..{n - 1}, got {i!r}")
        if isinstance(limit, (int, float)) and not isinstance(limit, bool):
            pair: Any = (-float(limit), float(limit))
        else:
            pair = limit
        try:
            a, b = (
                math.inf * s if v is None else float(v) for v, s in zip(pair, (-1, 1), strict=True)
            )
        except (TypeError, ValueError):
            raise ControlError(f"x_limits[{i}] must be L or (lo, hi), got {limit!r}") from None
        if math.isnan(a) or math.isnan(b) or not a < b:
            raise ControlError(f"x_limits[{i}] needs lo < hi, got {limit!r}")
        lo[i], hi[i] = a, b
    return lo, hi


def _samples(seconds: Any, dt: float, name: str, unit: str) -> int:
    """``seconds / dt`` as a whole number >= 1, or a one-line refusal."""
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)):
        raise ControlError(f"{name} must be a number of seconds, got {seconds!r}")
    count = round(seconds / dt) if math.isfinite(seconds) and seconds > 0 else 0
    if count < 1 or not math.isclose(count * dt, seconds, rel_tol=1e-6):
        raise ControlError(
            f"{name} must be a positive whole number of {unit} ({dt:g} s), got {seconds!r}"
        )  # noqa: E501
    return int(count)


def _weight(value: Any, size: int, name: str, definite: bool) -> np.ndarray:
    w = _as_numpy(value)
    if w.size == 1 and size == 1 or w.ndim == 0:
        w = np.eye(size) * float(w.reshape(-1)[0])
    elif w.shape == (size,):
        w = np.diag(w)
    if w.shape != (size, size) or not np.isfinite(w).all():
        raise ControlError(f"{name} must be a finite ({size}, {size}) matrix, got shape {w.shape}")
    w = 0.5 * (w + w.T)
    low = float(np.linalg.eigvalsh(w).min())
    if low < -1e-12 * max(1.0, float(np.abs(w).max())) or (definite and low <= 0):
        kind = "positive definite" if definite else "positive semi-definite"
        raise ControlError(f"{name} must be {kind}, its smallest eigenvalue is {low:g}")
    return w


def mpc_settings(
    n: int,
    dt: float,
    horizon_s: float,
    Q: Any,  # noqa: N803
    R: Any,  # noqa: N803
    u_bounds: tuple[Any, Any],
    x_limits: Any,
    x_eq: Any,
    period: float | None,
    outputs: tuple[int, ...],
    disturbance_time: float,
    solver: str,
) -> MPCSettings:
    """:class:`~flinn.feedback.mpc_core.MPCSettings` from a user's arguments, checked, for
    ``n`` states and ``m = len(outputs)`` inputs: ``u_bounds`` ``(lo, hi)``, numbers or
    ``(m,)``; the rest as :class:`MPCController` takes them. A mistake raises
    :class:`~flinn.errors.ControlError`."""
    m = len(outputs)
    p = 1 if period is None else _samples(period, dt, "period", "model periods")
    moves = _samples(horizon_s, p * dt, "horizon_s", "periods")
    lo, hi = (np.broadcast_to(np.asarray(b, dtype=np.float64), (m,)).copy() for b in u_bounds)
    x_lo, x_hi = state_limits(x_limits, n)
    target = np.zeros(n) if x_eq is None else _as_numpy(x_eq).reshape(-1)
    if target.shape != (n,) or not np.isfinite(target).all():
        raise ControlError(f"x_eq must be a finite state of {n} values, got {target.tolist()}")
    if ((target < x_lo) | (target > x_hi)).any():
        raise ControlError(f"x_eq = {target.tolist()} violates x_limits")
    tau = disturbance_time
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not tau >= 0:
        raise ControlError(f"disturbance_time must be seconds >= 0 or inf, got {tau!r}")
    return MPCSettings(
        dt=float(dt),
        period=p,
        moves=moves,
        Q=_weight(Q, n, "Q", definite=False),
        R=_weight(R, m, "R", definite=True),
        u_lo=lo,
        u_hi=hi,
        x_lo=x_lo,
        x_hi=x_hi,
        x_eq=target,
        outputs=outputs,
        disturbance_time=float(tau),
        solver=solver,
    )


class MPCController:
    """Constrained MPC on a learned model, ``u = ctrl(x)`` every :attr:`dt`, held between calls.

    Each move (every ``period`` seconds) one QP over ``horizon_s / period`` moves is solved
    through the learned linearisation (see :mod:`flinn.feedback.mpc_core` for the law): the
    stage cost ``(x - x_s)' Q (x - x_s) + (u - u_s)' R (u - u_s)`` in the plant's units, the
    input limits exact at the first move and on the previous solution's predicted states
    along the horizon, the state limits linearised the same way, a disturbance estimate that
    makes it offset-free. Between moves the input is held. A failed or infeasible solve
    falls back to the saturated LQR law (:attr:`K`, as
    ``LinearizingController(lqr=(Q, R), integral=False)``) and raises
    ``last_flags.fallback``; the input is never NaN.

    Args:
        model: a learned :class:`~flinn.models.FLNet` (or an object with its ``n``, ``m``,
            ``dt``, ``A``, ``B``, ``phi``, ``phi_inverse``, ``alpha``, ``beta``).
        horizon_s: the prediction horizon, s, a whole number of periods.
        Q: ``(n, n)`` positive semi-definite weight on ``x - x_eq`` (or ``n`` diagonal values).
        R: positive weight on ``u - u_eq`` (a number, ``m`` values or ``(m, m)``).
        u_limits: the input limits, as ``u_limit`` of the linearizing controller (None: the
            training range).
        x_limits: state limits, see :func:`state_limits` (None: none).
        x_eq: the target ``(n,)``, default the origin.
        period: seconds between solves, a whole number of ``model.dt`` (default ``dt``).
        outputs: the ``m`` state indices held offset-free (default: the model's own, as
            the linearizing controller's, :func:`~flinn.feedback.default_outputs`).
        disturbance_time: the disturbance estimator's time constant, s (0: dead-beat;
            ``math.inf``: no estimate, not offset-free).
        disturbance: the disturbance model, ``"input"`` (default: ``d = B d_v``, offset-free
            for the ``m`` outputs) or ``"state"`` (all ``n`` components of the one-step
            error). Measured on two learned C1 models (|u| <= 2, 20 moves of 50 ms, 6
            starts, 5 s; realized cost over the saturated linear law's): the control-recipe
            model 0.85x with "input" and 0.94x with "state" (the state estimate then chases
            the model's state-dependent error and the loop rings), the paper-loss model 1.11x
            and 1.05x; tau = 0.5 s against 0.05 s: no change with "input", 1.05x against
            1.18x with "state".
        solver: ``"daqp"`` (default), ``"osqp"`` or ``"proxsuite"``: the extra ``flinn[mpc]``.
        hold: what is held between solves: ``"v"`` (default: the move, as the lifted
            prediction assumes, ``u = sat(alpha(x) + beta(x) v)`` every sample) or ``"u"``
            (the input of the solve's sample; the default until 2026-12-21). On C3 with
            |x4| <= 10 holding u left the limit by 4.35 % of its width and holding v by
            none; on C1 the two cost the same within 0.1 % (docs/mpc_notes.md).
        input_model: how the QP predicts ``u_k = alpha(x_k) + beta(x_k) v_k`` along the
            horizon: ``"tangent"`` (default: ``alpha + beta v`` linearised in ``x`` on the
            predicted states, so the QP is the Gauss-Newton model of the cost, and the
            terminal weight and fallback gains weigh ``u - u_eq`` with it) or ``"frozen"``
            (``alpha``, ``beta`` held at the predicted states; the default until
            2026-12-21). On the arm's exact linearization (|dq1| <= 2.5, 20 starts) the
            tangent MPC costs 1.02x the nonlinear MPC of the arm, the frozen one 1.30x; on
            the learned C1 and C3 models both cost the same to 0.2 % (docs/mpc_notes.md).
        dt: the period the caller samples at; refused unless it is the model's.
    """

    def __init__(
        self,
        model: Any,
        horizon_s: float,
        Q: Any,  # noqa: N803
        R: Any,  # noqa: N803
        u_limits: Any = None,
        x_limits: Any = None,
        x_eq: Any = None,
        period: float | None = None,
        *,
        outputs: Sequence[int] | None = None,
        disturbance_time: float = 0.5,
        solver: str = "daqp",
        hold: str = "v",
        disturbance: str = "input",
        input_model: str = "tangent",
        dt: float | None = None,
    ) -> None:
        if solver not in QP_SOLVERS:
            raise ControlError(f"solver must be one of {', '.join(QP_SOLVERS)}, got {solver!r}")
        try:
            _solver_module(solver)
        except SolverMissing as exc:
            raise ControlError(str(exc)) from None
        model = controlling_model(model)
        self.maps = TorchMaps(model, dt)
        self.model, self.region = model, self.maps.region
        self.n, self.m, self.dt = int(model.n), self.maps.m, float(model.dt)
        a, b = _pair(model)
        if hold not in ("u", "v"):
            raise ControlError(f"hold must be 'u' or 'v', got {hold!r}")
        if disturbance not in ("input", "state"):
            raise ControlError(f"disturbance must be 'input' or 'state', got {disturbance!r}")
        if input_model not in ("frozen", "tangent"):
            raise ControlError(f"input_model must be 'frozen' or 'tangent', got {input_model!r}")
        settings = self._settings(
            horizon_s, Q, R, u_limits, x_limits, x_eq, period, outputs, disturbance_time, solver
        )
        self.settings = settings = replace(
            settings, hold=hold, disturbance=disturbance, input_model=input_model
        )
        try:
            self.core = MPCCore(self.maps, a, b, settings)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ControlError(f"MPC design failed: {exc}") from None
        self.last_flags: MPCFlags | None = None
        self.last_step: MPCStep | None = None

    def _settings(self, horizon_s, Q, R, u_limits, x_limits, x_eq, period, outputs, tau, solver):  # type: ignore[no-untyped-def]  # noqa: E501, N803
        bounds = input_bounds(u_limits, self.region, self.m)
        return mpc_settings(
            self.n, self.dt, horizon_s, Q, R, bounds, x_limits, x_eq, period,
            self._outputs(outputs), tau, solver,
        )  # fmt: skip

    def _outputs(self, outputs: Sequence[int] | None) -> tuple[int, ...]:
        if outputs is None:
            return default_outputs(self.model)
        out = tuple(outputs)
        if (
            len(out) != self.m
            or len(set(out)) != self.m
            or not all(isinstance(i, int) and 0 <= i < self.n for i in out)
        ):
            raise ControlError(f"outputs must be {self.m} distinct state indices, got {outputs!r}")
        return out

    # -- the contract -----------------------------------------------------------------------

    @property
    def x_eq(self) -> np.ndarray:
        """The target ``(n,)``."""
        return self.settings.x_eq

    @property
    def u_bounds(self) -> tuple[Any, Any]:
        """The input limits ``(lo, hi)``: floats for one input, ``(m,)`` arrays for several."""
        s = self.settings
        return (float(s.u_lo[0]), float(s.u_hi[0])) if self.m == 1 else (s.u_lo, s.u_hi)

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        """The fallback's LQR gain ``(m, n)`` at :attr:`dt` (``v = v_eq + K (z - z_eq)``)."""
        return self.core.K

    @property
    def moves(self) -> int:
        """Moves in the horizon."""
        return self.settings.moves

    @property
    def period(self) -> float:
        """Seconds between solves."""
        return self.settings.period * self.dt

    def reset(self, batch: int | None = None) -> None:
        """Forget every loop (estimate, previous solution, held input) for ``batch`` new ones;
        ``None``: the next call sets the batch size."""
        if batch is not None and (
            isinstance(batch, bool) or not isinstance(batch, int) or batch < 1
        ):
            raise ControlError(f"batch must be a positive int, got {batch!r}")
        self.core.reset(batch)
        self.last_flags = self.last_step = None

    def __call__(self, x: Any) -> Any:
        """The input to hold over the next period, ``(batch,)`` (``(batch, m)`` for several
        inputs), numpy for a numpy ``x`` and a float64 tensor on ``x``'s device for a tensor."""
        as_numpy = not isinstance(x, Tensor)
        xt = torch.as_tensor(x).detach()
        if xt.ndim != 2 or xt.shape[1] != self.n:
            raise ControlError(f"x must have shape (batch, {self.n}), got {tuple(xt.shape)}")
        xa = xt.to(device="cpu", dtype=torch.float64).numpy()
        if not np.isfinite(xa).all():
            rows = np.flatnonzero(~np.isfinite(xa).all(axis=1)).tolist()[:10]
            raise ControlError(f"x is not finite in rows {rows} (of {len(xa)})")
        try:
            step = self.core.step(xa)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        self.last_step = step
        u = step.u if self.m > 1 else step.u[:, 0]
        self.last_flags = self._flags(xa, u, step)
        if as_numpy:
            return u.copy()
        return torch.as_tensor(u.copy()).to(x.device)

    def _flags(self, x: np.ndarray, u: np.ndarray, step: MPCStep) -> MPCFlags:
        lo, hi = self.u_bounds
        tol = 1e-9 * (1.0 + np.abs(u))
        return MPCFlags(
            x_outside=self.region.outside(x),
            u_outside=(u < self.region.u_min) | (u > self.region.u_max),
            saturated=(u <= np.asarray(lo) + tol) | (u >= np.asarray(hi) - tol),
            fallback=step.fallback,
        )

    @property
    def predicted_states(self) -> np.ndarray | None:
        """The last solve's linearised predicted states ``(batch, N, n)`` at the moves' ends
        (NaN for a loop whose solve failed)."""
        return self.core.predicted_x

    def describe(self) -> dict[str, Any]:
        """The design as JSON-ready numbers."""
        return {"kind": "mpc", **self.settings.to_dict(), "K": self.K.tolist()}

    def __repr__(self) -> str:
        return (
            f"MPCController(n={self.n}, m={self.m}, dt={self.dt:g}, moves={self.moves}, "
            f"period={self.period:g}, solver={self.settings.solver!r}, x_eq={self.x_eq.tolist()})"
        )
