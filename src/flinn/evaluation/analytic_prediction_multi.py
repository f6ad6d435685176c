"""The analytic baseline for multi-input systems: the true system and the model's block chain.

The ``m``-input counterpart of :mod:`flinn.evaluation.analytic_prediction`, with the same
semantics (section IV.B of the paper): a known, possibly wrong model's
:class:`~flinn.analytic_multi.MultiInputLinearization` predicts the true system's
trajectories. The true system ``x' = f(x) + G(x) u`` and the block Brunovsky chain
``z' = A_c z + B_c v`` with ``v = b(x) + A(x) u`` (the model's drift and decoupling matrix at
the *true* state) are integrated together from ``x0`` and ``z0 = phi(x0)``; then
``x_hat = phi^{-1}(z)`` at every sample, by the single-input baseline's Newton.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import torch
from torch import Tensor

from ..analytic import AnalyticLinearization
from ..analytic_multi import MultiInputLinearization
from ..brunovsky import block_brunovsky
from ..errors import ArgumentError
from ..simulate import rk4_step
from ..systems.multi_input import MultiInputSystem
from .analytic_prediction import _STATES_PER_CALL, BaselinePrediction, _integrate, _map_back

__all__ = ["baseline_predict_multi"]

_METHODS = ("auto", "adaptive", "rk4")

#: ``u_fn(t)`` -> inputs (N, m) at time ``t`` seconds.
MultiInputFn = Callable[[float], Tensor]


def baseline_predict_multi(
    true_system: MultiInputSystem,
    linearization: MultiInputLinearization,
    x0: Tensor,
    inputs: np.ndarray | Tensor | MultiInputFn,
    times: Sequence[float] | np.ndarray,
    method: str = "auto",
    rtol: float = 1e-10,
    atol: float = 1e-12,
    substeps: int = 20,
    newton_block: int = 32,
) -> BaselinePrediction:
    """The analytic baseline for N trajectories of a multi-input system.

    Args:
        true_system: the system that generates the data.
        linearization: the model's feedback linearization (same n and m).
        x0: initial states (N, n).
        inputs: logged inputs (N, K, m), one per sample time, held over each sample interval
            (zero-order hold: ``u(t) = inputs[:, k]`` on ``[t_k, t_{k+1})``, how
            :func:`flinn.simulate_multi.simulate_multi` drives a system by default); or
            ``u_fn(t) -> (N, m)``, a continuous-time input evaluated at every stage.
        times: increasing sample times (K,), seconds; the first is the initial time.
        method: "rk4" (fixed-step RK4 with ``substeps`` steps per sample interval),
            "adaptive" (scipy DOP853 on the joint ODE of all N trajectories, ``rtol`` /
            ``atol``; one solve per sample interval for held inputs, whose jumps it must not
            step across) or "auto": adaptive for a smooth system and model driven by a
            continuous ``u_fn``, else rk4 (held inputs jump at every sample, so the adaptive
            solver restarts 400 times on a 2 s trajectory at 200 Hz).
        newton_block: samples mapped back through ``phi^{-1}`` together, as in
            :func:`~flinn.evaluation.analytic_prediction.baseline_predict`.

    Returns:
        A :class:`~flinn.evaluation.analytic_prediction.BaselinePrediction`; ``z`` is in the
        block layout of :func:`flinn.brunovsky.block_brunovsky` ``(relative_degree)``.
    """
    n, m = true_system.n, true_system.m
    if (linearization.n, linearization.m) != (n, m):
        raise ArgumentError(
            f"linearization has (n, m) = {(linearization.n, linearization.m)} but the system "
            f"has {(n, m)}"
        )
    if method not in _METHODS:
        raise ArgumentError(f"method must be one of {', '.join(_METHODS)}, got {method!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ArgumentError(f"substeps must be an integer >= 1, got {substeps!r}")
    x0 = _initial_states(x0, n)
    times = _sample_times(times)
    input_at, held = _input_at(inputs, x0.shape[0], times.size, m)
    if method == "auto":
        smooth = bool(true_system.smooth) and bool(linearization.model.smooth)
        method = "adaptive" if smooth and not held else "rk4"
    chain = _BlockChain(linearization.relative_degree)
    y0 = torch.cat([x0, linearization.phi(x0)], dim=1)
    if method == "rk4":
        xs, z = _rk4_split(true_system, linearization, chain, y0, input_at, times, substeps)
    else:
        interval = {"k": 0}

        def rhs(t: float, y: Tensor) -> Tensor:
            x, zz = y[:, :n], y[:, n:]
            u = input_at(interval["k"], t)
            v = linearization.input_to_v(x, u)
            return torch.cat([true_system.dynamics(x, u), chain(zz, v)], dim=1)

        def on_interval(k: int) -> None:
            interval["k"] = k

        ys = _integrate(rhs, y0, times, "adaptive", rtol, atol, substeps, None, held, on_interval)
        xs, z = ys[:, :, :n], ys[:, :, n:]
    x_hat, unconverged, worst = _map_back(_Coordinates(linearization), z, x0, newton_block)
    return BaselinePrediction(
        times=times.copy(),
        x_true=xs.numpy().copy(),
        x_hat=x_hat.numpy(),
        z=z.numpy().copy(),
        method=method,
        unconverged=unconverged,
        max_residual=worst,
    )


def _initial_states(x0: Tensor | np.ndarray, n: int) -> Tensor:
    x0 = torch.as_tensor(x0, dtype=torch.float64)
    if x0.ndim != 2 or x0.shape[1] != n or x0.shape[0] < 1:
        raise ArgumentError(f"x0 must have shape (N, {n}), got {tuple(x0.shape)}")
    return x0


def _sample_times(times: Sequence[float] | np.ndarray) -> np.ndarray:
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or times.size < 1 or not np.all(np.isfinite(times)):
        raise ArgumentError("times must be a non-empty 1-D array of finite sample times")
    if np.any(np.diff(times) <= 0):
        raise ArgumentError("times must be strictly increasing")
    return times


def _input_at(
    inputs: np.ndarray | Tensor | MultiInputFn, count: int, samples: int, m: int
) -> tuple[Callable[[int, float], Tensor], bool]:
    """``input_at(k, t) -> (N, m)`` during sample interval ``k``, and whether it is held."""
    if isinstance(inputs, (np.ndarray, Tensor)):
        table = torch.as_tensor(np.asarray(inputs), dtype=torch.float64)
        if table.shape != (count, samples, m):
            raise ArgumentError(
                f"inputs must have shape (N, K, m) = {(count, samples, m)}, "
                f"got {tuple(table.shape)}"
            )
        if not bool(torch.isfinite(table).all()):
            raise ArgumentError("inputs must be finite")
        return (lambda k, t: table[:, k]), True
    if not callable(inputs):
        raise ArgumentError("inputs must be an array (N, K, m) or a callable u_fn(t) -> (N, m)")

    def call(k: int, t: float) -> Tensor:
        u = torch.as_tensor(inputs(float(t)), dtype=torch.float64)
        if u.shape != (count, m):
            raise ArgumentError(f"u_fn(t) must return shape ({count}, {m}), got {tuple(u.shape)}")
        return u

    return call, False


class _BlockChain:
    """``z' = A_c z + B_c v`` of the block Brunovsky chain, for z (N, n) and v (N, m)."""

    def __init__(self, indices: Sequence[int]) -> None:
        a, b = block_brunovsky(indices)
        self.a_t = torch.from_numpy(a.T.copy())
        self.b_t = torch.from_numpy(b.T.copy())

    def __call__(self, z: Tensor, v: Tensor) -> Tensor:
        return z @ self.a_t + v @ self.b_t


class _Coordinates:
    """``phi`` of a multi-input linearization, inverted by the single-input baseline's Newton.

    That damped Newton (:meth:`flinn.analytic.AnalyticLinearization.phi_inverse_residual`)
    uses only ``phi``, ``phi_and_jacobian``, ``n`` and the two Newton settings: borrowed as
    it is, both baselines map back with the same iteration and the same acceptance rule.
    """

    phi_inverse_residual = AnalyticLinearization.phi_inverse_residual

    def __init__(self, linearization: MultiInputLinearization) -> None:
        self.phi = linearization.phi
        self.phi_and_jacobian = linearization.phi_and_jacobian
        self.n = linearization.n
        self.newton_tol = linearization.newton_tol
        self.newton_max_iter = linearization.newton_max_iter


def _rk4_split(
    true_system: MultiInputSystem,
    linearization: MultiInputLinearization,
    chain: _BlockChain,
    y0: Tensor,
    input_at: Callable[[int, float], Tensor],
    times: np.ndarray,
    substeps: int,
) -> tuple[Tensor, Tensor]:
    """Fixed-step RK4 of the joint ``[x | z]`` ODE, states ``(N, K, n)`` each, in three passes.

    As the single-input baseline's split RK4: z never feeds back into x or v, so per chunk of
    sample intervals, (1) RK4 on x alone records every stage's state and input, (2) v at all
    of them in a few large batched calls, (3) RK4 on z with those v: the joint RK4's
    arithmetic, with the Lie derivatives' per-call autograd cost paid a few times only.
    """
    count, width = y0.shape
    n = width // 2
    xs = torch.empty(count, times.size, n, dtype=torch.float64)
    zs = torch.empty(count, times.size, n, dtype=torch.float64)
    xs[:, 0], zs[:, 0] = y0[:, :n], y0[:, n:]
    x, z = y0[:, :n].clone(), y0[:, n:].clone()
    intervals = times.size - 1
    chunk = max(1, _STATES_PER_CALL // (4 * substeps * count))
    for first in range(0, intervals, chunk):
        span = range(first, min(intervals, first + chunk))
        stages = _StageRecorder(true_system, input_at)
        for k in span:
            stages.interval = k
            t0, h = float(times[k]), float(times[k + 1] - times[k]) / substeps
            for s in range(substeps):
                x = rk4_step(stages, t0 + s * h, x, h)
            xs[:, k + 1] = x
        seen = torch.stack(stages.x)  # (S, N, n)
        u_seen = torch.stack(stages.u)  # (S, N, m)
        parts = zip(
            seen.reshape(-1, n).split(_STATES_PER_CALL),
            u_seen.reshape(-1, u_seen.shape[-1]).split(_STATES_PER_CALL),
            strict=True,
        )
        v = torch.cat([linearization.input_to_v(xb, ub) for xb, ub in parts])
        v_stages = iter(v.reshape(u_seen.shape).unbind(0))

        def chain_rhs(t: float, zz: Tensor, v_stages: Iterator[Tensor] = v_stages) -> Tensor:
            return chain(zz, next(v_stages))

        for k in span:
            t0, h = float(times[k]), float(times[k + 1] - times[k]) / substeps
            for s in range(substeps):
                z = rk4_step(chain_rhs, t0 + s * h, z, h)
            zs[:, k + 1] = z
    return xs, zs


class _StageRecorder:
    """``rhs(t, x) = f(x) + G(x) u`` that records each RK4 stage's state and input."""

    def __init__(self, system: MultiInputSystem, input_at: Callable[[int, float], Tensor]) -> None:
        self.dynamics, self.input_at = system.dynamics, input_at
        self._key: tuple[int, float] = (-1, math.nan)
        self._u = torch.empty(0)
        self.interval = 0
        self.x: list[Tensor] = []
        self.u: list[Tensor] = []

    def __call__(self, t: float, x: Tensor) -> Tensor:
        key = (self.interval, t)
        if key != self._key:  # rk4_step asks twice for t + h/2: one evaluation
            self._key, self._u = key, self.input_at(self.interval, t)
        self.x.append(x)
        self.u.append(self._u)
        return self.dynamics(x, self._u)
