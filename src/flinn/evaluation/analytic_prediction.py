"""The paper's analytic baseline (section IV.B): the true system and the model's chain, together.

A known (possibly wrong) model's :class:`~flinn.analytic.AnalyticLinearization` predicts the
true system's trajectories: both are integrated in one ODE, and the chain's states are mapped
back through ``phi^{-1}``. This is an evaluation of the analytic model, measured the way the
learned one is.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.integrate import solve_ivp
from torch import Tensor

from ..analytic import AnalyticLinearization, state_batch
from ..errors import FlinnError
from ..simulate import rk4_step
from ..systems.base import ControlAffineSystem

__all__ = ["BaselinePrediction", "baseline_predict"]

_METHODS = ("auto", "adaptive", "rk4")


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
    x0 = state_batch(x0, n, "x0")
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
            y = rk4_step(rhs, t0 + s * h, y, h)
        out[:, k + 1] = y
    return out
