"""Lie derivatives by automatic differentiation and the analytic feedback-linearization baseline.

For a known (possibly wrong) model ``x' = f(x) + g(x) u`` with an output ``h`` of relative
degree ``n`` (section II.A of the paper), ``z = phi(x) = (h, L_f h, ..., L_f^{n-1} h)`` and
``v = L_f^n h + L_g L_f^{n-1} h u`` turn the model into the Brunovsky chain ``z' = A z + B v``.
:func:`baseline_predict` runs the paper's analytic baseline (section IV.B): the true system and
the chain are integrated together and the chain is mapped back through ``phi^{-1}``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.integrate import solve_ivp
from torch import Tensor

from .errors import FlinnError
from .systems.base import ControlAffineSystem

__all__ = [
    "AnalyticLinearization",
    "BaselinePrediction",
    "baseline_predict",
    "brunovsky",
    "input_gains",
    "lie_derivatives",
]

#: An output map ``h``: states (batch, n) -> (batch,).
Output = Callable[[Tensor], Tensor]

_METHODS = ("auto", "adaptive", "rk4")


def _first_state(x: Tensor) -> Tensor:
    return x[:, 0]


def _as_states(x: Tensor | np.ndarray | Sequence, n: int, name: str) -> Tensor:
    """``x`` as a float64 tensor of shape (batch, n), or a FlinnError naming ``name``."""
    x = torch.as_tensor(x, dtype=torch.float64)
    if x.ndim != 2 or x.shape[1] != n:
        raise FlinnError(f"{name} must have shape (batch, {n}), got {tuple(x.shape)}")
    return x


def _row_gradient(y: Tensor, x: Tensor, create_graph: bool) -> Tensor:
    """Per-row gradient of a row-wise function value ``y`` (batch,) w.r.t. ``x`` (batch, n).

    Row ``i`` of ``y`` depends only on row ``i`` of ``x``, so the gradient of ``y.sum()`` is the
    stack of the per-row gradients: one backward pass instead of a vmap.
    """
    if not y.requires_grad:  # y does not depend on x at all
        return torch.zeros_like(x)
    (grad,) = torch.autograd.grad(y.sum(), x, create_graph=create_graph, allow_unused=True)
    return torch.zeros_like(x) if grad is None else grad


def _lie_chain(
    system: ControlAffineSystem, x: Tensor, order: int, output: Output, gradients: int
) -> tuple[list[Tensor], list[Tensor], Tensor]:
    """``[h, ..., L_f^order h]``, the gradients of the first ``gradients`` of them, and f(x).

    Reverse mode, nested: ``L_f^{k+1} h = grad(L_f^k h) . f``; ``gradients <= order + 1``.
    Everything returned is detached. Nested forward mode
    (``torch.func.jvp`` over ``jvp``) gives the same numbers but measured 30x slower here
    (47 ms against 1.4 ms for C3's ``L_f^4 h`` on 50 states): the per-op cost of functorch's
    wrappers grows with the nesting depth, and the baseline's ODE evaluates this thousands
    of times.
    """
    if order < 0:
        raise FlinnError(f"order must be >= 0, got {order}")
    assert gradients <= order + 1
    with torch.enable_grad():
        x = x.detach().clone().requires_grad_(True)
        fx = system.f(x)
        values = [output(x)]
        if values[0].shape != x.shape[:1]:
            raise FlinnError(
                f"output h must map states (batch, n) to (batch,), got {tuple(values[0].shape)}"
            )
        grads: list[Tensor] = []
        for k in range(max(order, gradients)):
            # The graph of gradient k is only needed if L_f^{k+1} h is differentiated later.
            grad = _row_gradient(values[k], x, create_graph=k + 1 < max(order, gradients))
            if k < gradients:
                grads.append(grad)
            if k < order:
                values.append((grad * fx).sum(dim=1))
    return [v.detach() for v in values], [g.detach() for g in grads], fx.detach()


def lie_derivatives(
    system: ControlAffineSystem, x: Tensor, order: int, output: Output | None = None
) -> list[Tensor]:
    """``[h, L_f h, ..., L_f^order h]`` at states ``x`` (batch, n), each of shape (batch,).

    By automatic differentiation of ``system.f`` (any differentiable torch code; ``torch.sign``
    and ``torch.abs`` contribute their almost-everywhere derivatives). ``output`` is
    ``h: (batch, n) -> (batch,)``, default ``h(x) = x1``; ``f`` and ``h`` must act row by row.
    The results are detached float64 tensors.
    """
    x = _as_states(x, system.n, "x")
    values, _, _ = _lie_chain(system, x, order, output or _first_state, gradients=0)
    return values


def input_gains(
    system: ControlAffineSystem, x: Tensor, order: int | None = None, output: Output | None = None
) -> list[Tensor]:
    """``[L_g h, L_g L_f h, ..., L_g L_f^order h]`` at ``x`` (batch, n), each (batch,).

    ``order`` defaults to ``n - 1``, the gains that decide the relative degree.
    """
    x = _as_states(x, system.n, "x")
    order = system.n - 1 if order is None else order
    if order < 0:
        raise FlinnError(f"order must be >= 0, got {order}")
    _, grads, _ = _lie_chain(system, x, order, output or _first_state, gradients=order + 1)
    gx = system.g(x)
    return [(grad * gx).sum(dim=1) for grad in grads]


def brunovsky(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous Brunovsky pair: ``A`` (n, n) shifts the chain, ``B`` (n, 1) drives ``z_n``.

    Example:
        >>> A, B = brunovsky(3)
        >>> A.tolist(), B.ravel().tolist()
        ([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], [0.0, 0.0, 1.0])
    """
    if n < 1:
        raise FlinnError(f"n must be >= 1, got {n}")
    a = np.eye(n, k=1)
    b = np.zeros((n, 1))
    b[-1, 0] = 1.0
    return a, b


class AnalyticLinearization:
    """The feedback linearization of a known model through an output of relative degree n.

    ``z = phi(x) = (h, L_f h, ..., L_f^{n-1} h)``; with ``a = L_f^n h`` and
    ``b = L_g L_f^{n-1} h``, ``v = a + b u`` and ``u = alpha(x) + beta(x) v`` with
    ``alpha = -a / b``, ``beta = 1 / b``. All methods take states ``x`` (batch, n) and return
    detached float64 tensors; ``u`` and ``v`` are (batch,).

    Args:
        model: the model the linearization is derived from (e.g. ``C1().uncertain()``).
        output: ``h: (batch, n) -> (batch,)``, default ``h(x) = x1``.
        newton_tol: :meth:`phi_inverse` accepts a point when every component of
            ``phi(x) - z`` is below ``newton_tol * (1 + |z|)``.
        newton_max_iter: Newton iterations before :meth:`phi_inverse` gives up.

    Example:
        >>> import torch
        >>> from flinn.systems import C1
        >>> lin = AnalyticLinearization(C1())
        >>> x = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
        >>> lin.phi(x)
        tensor([[1.0000, 1.7400]], dtype=torch.float64)
        >>> torch.allclose(lin.phi_inverse(lin.phi(x), torch.zeros(1, 2)), x, atol=1e-12)
        True
    """

    def __init__(
        self,
        model: ControlAffineSystem,
        output: Output | None = None,
        *,
        newton_tol: float = 1e-9,
        newton_max_iter: int = 50,
    ) -> None:
        if newton_tol <= 0:
            raise FlinnError(f"newton_tol must be > 0, got {newton_tol}")
        if newton_max_iter < 1:
            raise FlinnError(f"newton_max_iter must be >= 1, got {newton_max_iter}")
        self.model = model
        self.output = output or _first_state
        self.newton_tol = float(newton_tol)
        self.newton_max_iter = int(newton_max_iter)

    @property
    def n(self) -> int:
        """State dimension (and relative degree the output must have)."""
        return self.model.n

    def __repr__(self) -> str:
        return f"AnalyticLinearization(model={self.model!r})"

    # -- coordinates -------------------------------------------------------------------------

    def phi(self, x: Tensor) -> Tensor:
        """``z = (h, L_f h, ..., L_f^{n-1} h)`` for states (batch, n), shape (batch, n)."""
        x = _as_states(x, self.n, "x")
        values, _, _ = _lie_chain(self.model, x, self.n - 1, self.output, gradients=0)
        return torch.stack(values, dim=1)

    def phi_and_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``phi(x)`` (batch, n) and its Jacobian ``d phi_i / d x_j`` (batch, n, n)."""
        x = _as_states(x, self.n, "x")
        values, grads, _ = _lie_chain(self.model, x, self.n - 1, self.output, gradients=self.n)
        return torch.stack(values, dim=1), torch.stack(grads, dim=1)

    def phi_inverse(self, z: Tensor, x_guess: Tensor, strict: bool = True) -> Tensor:
        """States ``x`` (batch, n) with ``phi(x) = z``, by damped Newton from ``x_guess``.

        ``strict=False`` returns the last iterate where Newton did not converge instead of
        raising (see :meth:`phi_inverse_residual` to know where).

        Batched: every row has its own Newton iteration, damped by halving the step until
        either the natural monotonicity test holds (Deuflhard: the simplified Newton
        correction ``J(x)^{-1} (phi(x + t dx) - z)`` shrinks) or the scaled residual
        decreases. Each test alone stalled on C3: the residual test crawls along a badly
        scaled valley (``L_f^3 h`` in the thousands where ``x1`` is a few radians), the
        affine-invariant one creeps up to a kink of ``phi`` (C3's ``|x1 - x3|``) with the
        Jacobian of the wrong side. Raises :class:`FlinnError` naming how many points failed and
        the largest scaled residual ``|phi(x) - z| / (1 + |z|)`` when some point does not
        get below ``newton_tol`` within ``newton_max_iter`` iterations.
        """
        x, res = self.phi_inverse_residual(z, x_guess)
        failed = ~(res <= self.newton_tol)
        if strict and bool(failed.any()):
            count = int(failed.sum())
            worst = float(res[failed].nan_to_num(nan=math.inf).max())
            raise FlinnError(
                f"phi_inverse did not converge at {count} of {z.shape[0]} points: max scaled "
                f"residual |phi(x) - z| / (1 + |z|) = {worst:.3g} > newton_tol = "
                f"{self.newton_tol:.3g} within {self.newton_max_iter} Newton iterations"
            )
        return x

    def phi_inverse_residual(self, z: Tensor, x_guess: Tensor) -> tuple[Tensor, Tensor]:
        """Newton's iterate (batch, n) and its scaled residual (batch,), without a verdict."""
        z = _as_states(z, self.n, "z")
        x = _as_states(x_guess, self.n, "x_guess").clone()
        if x.shape != z.shape:
            raise FlinnError(f"x_guess has shape {tuple(x.shape)} but z has {tuple(z.shape)}")
        scale = 1.0 + z.abs()
        eps = torch.finfo(torch.float64).eps
        stop = 16 * eps  # a row stops at round-off level; newton_tol decides acceptance
        res = ((self.phi(x) - z) / scale).abs().amax(dim=1)
        active = ~(res <= stop)  # includes non-finite residuals
        for _ in range(self.newton_max_iter):
            rows = active.nonzero().squeeze(1)
            if rows.numel() == 0:
                break
            xa, za, sa = x[rows], z[rows], scale[rows]
            value, jac = self.phi_and_jacobian(xa)
            inv = _inverse(jac)
            step = -(inv @ (value - za).unsqueeze(-1)).squeeze(-1)
            size = step.norm(dim=1)
            merit = ((value - za) / sa).norm(dim=1)
            tiny = step.abs().amax(dim=1) <= 1e-13 * (1.0 + xa.abs().amax(dim=1))
            x_new, res_new = xa.clone(), res[rows].clone()
            x_new[tiny] += step[tiny]  # already converged to round-off: take the step, stop
            accepted = torch.zeros(rows.numel(), dtype=torch.bool)
            t = torch.ones(rows.numel(), dtype=torch.float64)
            pending = torch.isfinite(step).all(dim=1) & ~tiny
            for _ in range(30):
                idx = pending.nonzero().squeeze(1)
                if idx.numel() == 0:
                    break
                cand = xa[idx] + t[idx, None] * step[idx]
                rc = self.phi(cand) - za[idx]
                simplified = (inv[idx] @ rc.unsqueeze(-1)).squeeze(-1).norm(dim=1)
                natural = simplified <= (1.0 - t[idx] / 4) * size[idx]
                decrease = (rc / sa[idx]).norm(dim=1) <= (1.0 - 1e-4 * t[idx]) * merit[idx]
                ok = torch.isfinite(rc).all(dim=1) & (natural | decrease)
                good = idx[ok]
                x_new[good] = cand[ok]
                res_new[good] = (rc[ok] / sa[idx[ok]]).abs().amax(dim=1)
                accepted[good] = True
                pending[good] = False
                t[idx[~ok]] *= 0.5
            x[rows], res[rows] = x_new, res_new
            # Rows whose damping found no acceptable step stop too; the check below decides.
            active[rows] = accepted & ~(res_new <= stop)
        return x, res

    # -- input transformation ----------------------------------------------------------------

    def drift_and_gain(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``a = L_f^n h`` and ``b = L_g L_f^{n-1} h`` at ``x`` (batch, n), each (batch,)."""
        x = _as_states(x, self.n, "x")
        _, grads, fx = _lie_chain(self.model, x, self.n - 1, self.output, gradients=self.n)
        a = (grads[-1] * fx).sum(dim=1)
        b = (grads[-1] * self.model.g(x)).sum(dim=1)
        return a, b

    def alpha(self, x: Tensor) -> Tensor:
        """``alpha(x) = -L_f^n h / L_g L_f^{n-1} h``, shape (batch,)."""
        a, b = self.drift_and_gain(x)
        return -a / b

    def beta(self, x: Tensor) -> Tensor:
        """``beta(x) = 1 / L_g L_f^{n-1} h``, shape (batch,)."""
        _, b = self.drift_and_gain(x)
        return 1.0 / b

    def input_to_v(self, x: Tensor, u: Tensor) -> Tensor:
        """New input ``v = L_f^n h + L_g L_f^{n-1} h u`` for ``x`` (batch, n), ``u`` (batch,)."""
        a, b = self.drift_and_gain(x)
        return a + b * torch.as_tensor(u, dtype=torch.float64).reshape(-1)

    def v_to_input(self, x: Tensor, v: Tensor) -> Tensor:
        """Original input ``u = alpha(x) + beta(x) v`` for ``x`` (batch, n), ``v`` (batch,)."""
        a, b = self.drift_and_gain(x)
        return (torch.as_tensor(v, dtype=torch.float64).reshape(-1) - a) / b

    # -- validity ----------------------------------------------------------------------------

    def check_relative_degree(self, x_samples: Tensor, tol: float = 1e-8) -> None:
        """Raise :class:`FlinnError` unless the output has relative degree n at every sample.

        At each state (batch, n), ``L_g L_f^k h`` must vanish for ``k < n - 1`` and
        ``L_g L_f^{n-1} h`` must not, both relative to ``|grad L_f^k h| |g|`` (so ``tol`` is a
        bound on the cosine between the gradient and ``g``, independent of units).
        """
        x = _as_states(x_samples, self.n, "x_samples")
        _, grads, _ = _lie_chain(self.model, x, self.n - 1, self.output, gradients=self.n)
        gx = self.model.g(x)
        g_norm = gx.norm(dim=1)
        count = x.shape[0]
        for k, grad in enumerate(grads):
            gain = (grad * gx).sum(dim=1).abs()
            bound = tol * grad.norm(dim=1) * g_norm
            if not bool(torch.isfinite(gain).all()):
                bad = int((~torch.isfinite(gain)).sum())
                raise FlinnError(f"L_g L_f^{k} h is not finite at {bad} of {count} sampled states")
            if k < self.n - 1:
                bad = gain > bound
                if bool(bad.any()):
                    raise FlinnError(
                        f"relative degree with the chosen output is not n = {self.n}: "
                        f"L_g L_f^{k} h is nonzero at {int(bad.sum())} of {count} sampled "
                        f"states (max |L_g L_f^{k} h| = {float(gain.max()):.3g}), so the "
                        f"relative degree there is {k + 1}"
                    )
            else:
                bad = ~(gain > bound)
                if bool(bad.any()):
                    raise FlinnError(
                        f"relative degree with the chosen output is not n = {self.n}: "
                        f"L_g L_f^{k} h vanishes at {int(bad.sum())} of {count} sampled states"
                    )


def _inverse(jac: Tensor) -> Tensor:
    """Row-wise inverse of Jacobians (batch, n, n); pseudo-inverse where one is singular."""
    inv, info = torch.linalg.inv_ex(jac)
    bad = (info != 0) | ~torch.isfinite(inv).flatten(1).all(dim=1)
    if bool(bad.any()):
        inv[bad] = torch.linalg.pinv(jac[bad])
    return inv


@dataclass(frozen=True)
class BaselinePrediction:
    """The analytic baseline on N trajectories sampled at K times (numpy float64).

    Attributes:
        times: sample times, seconds, (K,).
        x_true: states of the true system, (N, K, n) (the ``restart`` states when given).
        x_hat: states predicted through the linearization, ``phi^{-1}(z)``, (N, K, n).
        z: the Brunovsky chain's states, (N, K, n).
        method: the integrator that ran, "adaptive" or "rk4".
        unconverged: samples where Newton did not reach ``newton_tol`` (x_hat there is the
            last iterate); max_residual: the largest scaled residual among them.
    """

    times: np.ndarray
    x_true: np.ndarray
    x_hat: np.ndarray
    z: np.ndarray
    method: str = ""
    unconverged: int = 0
    max_residual: float = 0.0

    @property
    def error(self) -> np.ndarray:
        """``|x_hat - x_true|``, (N, K, n)."""
        return np.abs(self.x_hat - self.x_true)


def baseline_predict(
    true_system: ControlAffineSystem,
    linearization: AnalyticLinearization,
    x0: Tensor,
    u_fn: Callable[[float], Tensor],
    times: Sequence[float] | np.ndarray,
    method: str = "auto",
    rtol: float = 1e-10,
    atol: float = 1e-12,
    substeps: int = 20,
    restart: np.ndarray | None = None,
    measurement_offsets: np.ndarray | None = None,
) -> BaselinePrediction:
    """The paper's analytic baseline (section IV.B) for N trajectories.

    Integrates, in one ODE, the true system ``x' = f(x) + g(x) u(t)`` and the Brunovsky chain
    ``z' = A z + B v`` with ``v = linearization.input_to_v(x, u(t))`` computed from the
    (possibly wrong) model on the *true* state, from ``x(t0) = x0`` and ``z(t0) = phi(x0)``;
    then ``x_hat = phi^{-1}(z)`` at each sample, Newton starting from the previous sample's
    ``x_hat`` (``x0`` at the first), never from the true state.

    Args:
        true_system: the system that generates the data.
        linearization: the model's feedback linearization.
        x0: initial states (N, n).
        u_fn: ``u_fn(t) -> (N,)``, the input at any time t (seconds).
        times: increasing sample times (K,), seconds; the first is the initial time.
        method: "adaptive" (scipy DOP853 on all N trajectories as one ODE of dimension
            N * 2n, ``rtol``/``atol``), "rk4" (fixed-step RK4 with ``substeps`` steps per
            sample interval) or "auto": adaptive when both the true system and the model are
            ``smooth``, else rk4. Where f or v jumps (C3: sgn(x4) friction, and the kink of
            k'(x1 - x3) in L_f^3 h), the joint adaptive step collapses at every jump of every
            trajectory: for 10 C3 trajectories (2 s, 200 Hz) DOP853 at rtol 1e-10 had not
            finished after 420 s where RK4 with 20 substeps took 80 s. The price is
            accuracy: RK4 across a jump is first order, so even the exact model drifts (on
            one C3 trajectory, max |x_hat - x| 14 with h = 0.25 ms against 4e-5 adaptive).
        restart: optional recorded states (N, K, n): the true state is reset to
            ``restart[:, k]`` at every sample time, for data with process noise where the
            recorded state is the truth after a noise kick. ``x_true`` is then ``restart``.
        measurement_offsets: optional measurement noise (N, K, n): the linearization sees
            ``x + measurement_offsets[:, k]`` during sample interval k (a sampled sensor
            held between samples), and starts from ``phi(x0 + measurement_offsets[:, 0])``.

    Returns:
        A :class:`BaselinePrediction`.
    """
    n = true_system.n
    if linearization.n != n:
        raise FlinnError(f"linearization has n = {linearization.n} but the system has n = {n}")
    if method not in _METHODS:
        raise FlinnError(f"method must be one of {', '.join(_METHODS)}, got {method!r}")
    if substeps < 1:
        raise FlinnError(f"substeps must be >= 1, got {substeps}")
    x0 = _as_states(x0, n, "x0")
    count = x0.shape[0]
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or times.size < 1 or not np.all(np.isfinite(times)):
        raise FlinnError("times must be a non-empty 1-D array of finite sample times")
    if np.any(np.diff(times) <= 0):
        raise FlinnError("times must be strictly increasing")
    if restart is not None:
        restart = np.asarray(restart, dtype=np.float64)
        if restart.shape != (count, times.size, n):
            raise FlinnError(
                f"restart must have shape (N, K, n) = {(count, times.size, n)}, got {restart.shape}"
            )
        if not np.all(np.isfinite(restart)):
            raise FlinnError("restart contains non-finite states")
    if measurement_offsets is not None:
        measurement_offsets = np.asarray(measurement_offsets, dtype=np.float64)
        if measurement_offsets.shape != (count, times.size, n):
            raise FlinnError(
                "measurement_offsets must have shape (N, K, n) = "
                f"{(count, times.size, n)}, got {measurement_offsets.shape}"
            )
        offsets = torch.from_numpy(measurement_offsets)
    else:
        offsets = torch.zeros(count, times.size, n, dtype=torch.float64)
    interval = {"k": 0}
    if method == "auto":
        smooth = bool(true_system.smooth) and bool(linearization.model.smooth)
        method = "adaptive" if smooth else "rk4"

    def input_at(t: float) -> Tensor:
        u = torch.as_tensor(u_fn(float(t)), dtype=torch.float64).reshape(-1)
        if u.numel() != count:
            raise FlinnError(f"u_fn(t) must return {count} inputs (one per trajectory)")
        return u

    def rhs(t: float, y: Tensor) -> Tensor:
        """Joint derivative of y = [x | z], (N, 2n)."""
        x, z = y[:, :n], y[:, n:]
        u = input_at(t)
        dx = true_system.dynamics(x, u)
        v = linearization.input_to_v(x + offsets[:, interval["k"]], u)
        return torch.cat([dx, z[:, 1:], v[:, None]], dim=1)

    z0 = linearization.phi(x0 + offsets[:, 0])
    y0 = torch.cat([x0 if restart is None else torch.from_numpy(restart[:, 0]), z0], dim=1)
    per_sample = restart is not None or measurement_offsets is not None

    def on_interval(k: int) -> None:
        interval["k"] = k

    ys = _integrate(rhs, y0, times, method, rtol, atol, substeps, restart, per_sample, on_interval)
    x_true = ys[:, :, :n] if restart is None else torch.from_numpy(restart)
    z = ys[:, :, n:]
    x_hat = torch.empty_like(z)
    guess = x0 + offsets[:, 0]
    unconverged, worst = 0, 0.0
    for k in range(times.size):
        # The wrong model's chain can leave phi's range; one point that Newton does not
        # settle must not void the whole evaluation: keep the iterate and count it.
        x_k, res = linearization.phi_inverse_residual(z[:, k], guess)
        bad = ~(res <= linearization.newton_tol)
        if bool(bad.any()):
            unconverged += int(bad.sum())
            worst = max(worst, float(res[bad].nan_to_num(nan=math.inf).max()))
        x_hat[:, k] = x_k
        finite = torch.isfinite(x_k).all(dim=1, keepdim=True)
        guess = torch.where(finite, x_k, guess)
    return BaselinePrediction(
        times=times.copy(),
        x_true=x_true.numpy().copy(),
        x_hat=x_hat.numpy(),
        z=z.numpy().copy(),
        method=method,
        unconverged=unconverged,
        max_residual=worst,
    )


def _integrate(
    rhs: Callable[[float, Tensor], Tensor],
    y0: Tensor,
    times: np.ndarray,
    method: str,
    rtol: float,
    atol: float,
    substeps: int,
    restart: np.ndarray | None,
    per_sample: bool = False,
    on_interval: Callable[[int], None] | None = None,
) -> Tensor:
    """States (N, K, 2n) of ``y' = rhs(t, y)`` at ``times``; x reset to ``restart`` if given.

    ``per_sample``: integrate one sample interval at a time (the right-hand side changes at
    samples), calling ``on_interval(k)`` before interval k.
    """
    per_sample = per_sample or restart is not None
    count, width = y0.shape
    n = width // 2
    out = torch.empty(count, times.size, width, dtype=torch.float64)
    out[:, 0] = y0
    if times.size == 1:
        return out
    if method == "adaptive":

        def fun(t: float, y: np.ndarray) -> np.ndarray:
            return rhs(t, torch.from_numpy(y).reshape(count, width)).reshape(-1).numpy()

        # One solve over the whole horizon unless the state is reset at every sample.
        spans = [(k, k + 1) for k in range(times.size - 1)] if per_sample else [(0, times.size - 1)]
        for first, last in spans:
            if on_interval is not None:
                on_interval(first)
            start = out[:, first].clone()
            if restart is not None:
                start[:, :n] = torch.from_numpy(restart[:, first])
            sol = solve_ivp(
                fun,
                (times[first], times[last]),
                start.reshape(-1).numpy(),
                method="DOP853",
                t_eval=times[first : last + 1],
                rtol=rtol,
                atol=atol,
            )
            if sol.status != 0:
                raise FlinnError(
                    f"adaptive integration failed at t = {sol.t[-1]:.6g}: {sol.message}"
                )
            steps = last - first
            values = torch.from_numpy(sol.y[:, 1:].copy()).reshape(count, width, steps)
            out[:, first + 1 : last + 1] = values.permute(0, 2, 1)
        return out
    y = y0.clone()
    for k in range(times.size - 1):
        if on_interval is not None:
            on_interval(k)
        if restart is not None:
            y[:, :n] = torch.from_numpy(restart[:, k])
        t0, h = float(times[k]), float(times[k + 1] - times[k]) / substeps
        for s in range(substeps):
            t = t0 + s * h
            k1 = rhs(t, y)
            k2 = rhs(t + h / 2, y + (h / 2) * k1)
            k3 = rhs(t + h / 2, y + (h / 2) * k2)
            k4 = rhs(t + h, y + h * k3)
            y = y + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        out[:, k + 1] = y
    return out
