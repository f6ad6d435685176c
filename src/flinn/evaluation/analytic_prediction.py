"""The paper's analytic baseline (section IV.B): the true system and the model's chain, together.

A known (possibly wrong) model's :class:`~flinn.analytic.AnalyticLinearization` predicts the
true system's trajectories: the true system ``x' = f(x) + G(x) u`` and the (block) Brunovsky
chain ``z' = A_c z + B_c v`` with ``v = b(x) + A(x) u`` (the model's drift and decoupling
matrix at the *true* state) are integrated in one ODE, and the chain's states are mapped back
through ``phi^{-1}``. This is an evaluation of the analytic model, measured the way the
learned one is. One input is one chain.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.integrate import solve_ivp
from torch import Tensor

from ..analytic import AnalyticLinearization, state_batch
from ..errors import ArgumentError, FlinnError
from ..simulate import rk4_step
from ..systems.base import ControlAffineSystem

__all__ = ["BaselinePrediction", "baseline_predict"]

_METHODS = ("auto", "adaptive", "rk4")
# States per batched evaluation of v (Lie derivatives by nested autograd): per-call overhead
# dominates below a few thousand states, memory above ~10^5 (C3: 84 us per state at 50 states
# a call, 1.5 us at 8,000-32,000, 2.7 us at 128,000).
_STATES_PER_CALL = 1 << 14

#: ``u_fn(t)`` -> inputs (N, m) (or (N,) for one input) at time ``t`` seconds.
InputFn = Callable[[float], Tensor]


@dataclass(frozen=True)
class BaselinePrediction:
    """The analytic baseline on N trajectories sampled at K times (numpy float64).

    Attributes:
        times: sample times, seconds, (K,).
        x_true: states of the true system, (N, K, n) (the ``restart`` states when given).
        x_hat: states predicted through the linearization, ``phi^{-1}(z)``, (N, K, n).
        z: the chain's states, (N, K, n), in the block layout of
            :func:`flinn.brunovsky.block_brunovsky` ``(relative_degree)``.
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


# Long: 40 lines of docstring for the public arguments, then one body of checks and one ODE.
def baseline_predict(
    true_system: ControlAffineSystem,
    linearization: AnalyticLinearization,
    x0: Tensor,
    u_fn: InputFn | np.ndarray | Tensor,
    times: Sequence[float] | np.ndarray,
    method: str = "auto",
    rtol: float = 1e-10,
    atol: float = 1e-12,
    substeps: int = 20,
    restart: np.ndarray | None = None,
    measurement_offsets: np.ndarray | None = None,
    newton_block: int = 32,
) -> BaselinePrediction:
    """The paper's analytic baseline (section IV.B) for N trajectories.

    Integrates, in one ODE, the true system ``x' = f(x) + G(x) u(t)`` and the chain
    ``z' = A_c z + B_c v`` with ``v = linearization.input_to_v(x, u(t))`` computed from the
    (possibly wrong) model on the *true* state, from ``x(t0) = x0`` and ``z(t0) = phi(x0)``;
    then ``x_hat = phi^{-1}(z)`` at each sample, Newton starting from the previous sample's
    ``x_hat`` (``x0`` at the first), never from the true state.

    Args:
        true_system: the system that generates the data.
        linearization: the model's feedback linearization (same n and m).
        x0: initial states (N, n).
        u_fn: ``u_fn(t) -> (N, m)`` (or (N,) for one input), the input at any time t
            (seconds); or logged inputs (N, K, m) (or (N, K)), one per sample time, held over
            each sample interval (zero-order hold, how :func:`flinn.simulate.simulate`
            drives a system with m >= 2 inputs by default).
        times: increasing sample times (K,), seconds; the first is the initial time.
        method: "adaptive" (scipy DOP853 on all N trajectories as one ODE of dimension
            N * 2n, ``rtol``/``atol``; one solve per sample interval for held inputs, whose
            jumps it must not step across), "rk4" (fixed-step RK4 with ``substeps`` steps
            per sample interval) or "auto": adaptive when both the true system and the model
            are ``smooth`` and the input is a continuous ``u_fn``, else rk4. Where f or v
            jumps (C3: sgn(x4) friction, and the kink of k'(x1 - x3) in L_f^3 h), the joint
            adaptive step collapses at every jump of every trajectory: for 10 C3
            trajectories (2 s, 200 Hz) DOP853 at rtol 1e-10 had not finished after 420 s
            where RK4 with 20 substeps took 80 s. The price is accuracy: RK4 across a jump
            is first order, so even the exact model drifts (on one C3 trajectory, max
            |x_hat - x| 14 with h = 0.25 ms against 4e-5 adaptive).
        restart: optional recorded states (N, K, n): the true state is reset to
            ``restart[:, k]`` at every sample time, for data with process noise where the
            recorded state is the truth after a noise kick. ``x_true`` is then ``restart``.
        measurement_offsets: optional measurement noise (N, K, n): the linearization sees
            ``x + measurement_offsets[:, k]`` during sample interval k (a sampled sensor
            held between samples), and starts from ``phi(x0 + measurement_offsets[:, 0])``.
        newton_block: samples mapped back through ``phi^{-1}`` together (see
            :func:`_map_back`); 1 is one sample at a time.

    Returns:
        A :class:`BaselinePrediction`.
    """
    n, m = true_system.n, true_system.m
    if (linearization.n, linearization.m) != (n, m):
        raise ArgumentError(
            f"linearization has n = {linearization.n}, m = {linearization.m} but the system "
            f"has n = {n}, m = {m}"
        )
    if method not in _METHODS:
        raise ArgumentError(f"method must be one of {', '.join(_METHODS)}, got {method!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ArgumentError(f"substeps must be an integer >= 1, got {substeps!r}")
    x0 = state_batch(x0, n, "x0")
    count = x0.shape[0]
    times = _sample_times(times)
    restart = _per_sample("restart", restart, (count, times.size, n))
    offsets = _per_sample("measurement_offsets", measurement_offsets, (count, times.size, n))
    offsets_t = torch.zeros(count, times.size, n) if offsets is None else torch.from_numpy(offsets)
    offsets_t = offsets_t.to(torch.float64)
    input_at, held = _input_at(u_fn, count, times.size, m)
    if method == "auto":
        smooth = bool(true_system.smooth) and bool(linearization.model.smooth)
        method = "adaptive" if smooth and not held else "rk4"
    chain = _BlockChain(linearization.relative_degree)
    z0 = linearization.phi(x0 + offsets_t[:, 0])
    y0 = torch.cat([x0 if restart is None else torch.from_numpy(restart[:, 0]), z0], dim=1)
    if method == "rk4":
        # v depends on x and u only, never on z: integrate x, evaluate v at every RK4 stage in
        # large batches, then integrate z (the same arithmetic as one joint RK4).
        xs, z = _rk4_split(
            true_system, linearization, chain, y0, input_at, times, substeps, restart, offsets_t
        )
    else:
        interval = {"k": 0}

        def rhs(t: float, y: Tensor) -> Tensor:
            """Joint derivative of y = [x | z], (N, 2n)."""
            x, zz = y[:, :n], y[:, n:]
            u = input_at(interval["k"], t)
            v = linearization.input_to_v(x + offsets_t[:, interval["k"]], u)
            return torch.cat([true_system.dynamics(x, u), chain(zz, v)], dim=1)

        def on_interval(k: int) -> None:
            interval["k"] = k

        per_sample = held or restart is not None or offsets is not None
        ys = _adaptive(rhs, y0, times, rtol, atol, restart, per_sample, on_interval)
        xs, z = ys[:, :, :n], ys[:, :, n:]
    x_true = xs if restart is None else torch.from_numpy(restart)
    x_hat, unconverged, worst = _map_back(linearization, z, x0 + offsets_t[:, 0], newton_block)
    return BaselinePrediction(
        times=times.copy(),
        x_true=x_true.numpy().copy(),
        x_hat=x_hat.numpy(),
        z=z.numpy().copy(),
        method=method,
        unconverged=unconverged,
        max_residual=worst,
    )


def _sample_times(times: Sequence[float] | np.ndarray) -> np.ndarray:
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or times.size < 1 or not np.all(np.isfinite(times)):
        raise ArgumentError("times must be a non-empty 1-D array of finite sample times")
    if np.any(np.diff(times) <= 0):
        raise ArgumentError("times must be strictly increasing")
    return times


def _per_sample(name: str, values: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray | None:
    """Recorded states or offsets (N, K, n) as float64, checked; None stays None."""
    if values is None:
        return None
    values = np.asarray(values, dtype=np.float64)
    if values.shape != shape:
        raise ArgumentError(f"{name} must have shape (N, K, n) = {shape}, got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ArgumentError(f"{name} contains non-finite values")
    return values


def _input_at(
    inputs: np.ndarray | Tensor | InputFn, count: int, samples: int, m: int
) -> tuple[Callable[[int, float], Tensor], bool]:
    """``input_at(k, t) -> (N, m)`` during sample interval ``k``, and whether it is held."""
    if isinstance(inputs, (np.ndarray, Tensor)):
        table = torch.as_tensor(np.asarray(inputs), dtype=torch.float64)
        if m == 1 and table.ndim == 2:
            table = table.unsqueeze(-1)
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
        if m == 1 and u.shape == (count,):
            return u.unsqueeze(-1)
        if u.shape != (count, m):
            want = f"({count},)" if m == 1 else f"({count}, {m})"
            raise ArgumentError(f"u_fn(t) must return shape {want}, got {tuple(u.shape)}")
        return u

    return call, False


class _BlockChain:
    """``z' = A_c z + B_c v`` of the block Brunovsky chain, for z (N, n) and v (N, m).

    By indexing, not a product with ``A_c`` and ``B_c``: each state's derivative is the next
    state of its chain, the last one's is ``v_j``, the same floats as ``(z[1:], v)``.
    """

    def __init__(self, indices: Sequence[int]) -> None:
        ends = np.cumsum(indices)
        self.last = torch.as_tensor(ends - 1)
        inner = np.setdiff1d(np.arange(int(ends[-1])), ends - 1)
        self.inner, self.next = torch.as_tensor(inner), torch.as_tensor(inner + 1)

    def __call__(self, z: Tensor, v: Tensor) -> Tensor:
        dz = torch.empty_like(z)
        dz[:, self.inner] = z[:, self.next]
        dz[:, self.last] = v
        return dz


def _map_back(
    linearization: AnalyticLinearization, z: Tensor, first_guess: Tensor, block: int
) -> tuple[Tensor, int, float]:
    """``x_hat = phi^{-1}(z)`` at every sample (N, K, n), Newton from the previous sample.

    One sample at a time, Newton starts from the previous sample's ``x_hat`` (``first_guess``
    at the first), never from the true state. ``phi`` is a diffeomorphism where the
    linearization is valid, so Newton's root does not depend on where it starts: the samples
    of a block of ``block`` are solved together from the last ``x_hat`` before the block (one
    batched Newton instead of ``block`` sequential ones, whose cost is per call), and only a
    point that does not converge so is solved again from its previous sample's ``x_hat``, the
    one-at-a-time rule. The wrong model's chain can leave phi's range; a point Newton does
    not settle must not void the evaluation: its last iterate is kept and counted.

    Returns ``(x_hat, unconverged count, largest scaled residual among them)``.
    """
    if isinstance(block, bool) or not isinstance(block, int) or block < 1:
        raise FlinnError(f"newton_block must be a positive int, got {block!r}")
    count, samples, n = z.shape
    tol = linearization.newton_tol
    x_hat = torch.empty_like(z)
    guess = first_guess
    unconverged, worst = 0, 0.0
    for b0 in range(0, samples, block):
        zb = z[:, b0 : b0 + block]  # (N, B, n)
        width = zb.shape[1]
        starts = guess[:, None].expand_as(zb).reshape(-1, n)
        xb, rb = linearization.phi_inverse_residual(zb.reshape(-1, n), starts)
        xb, rb = xb.reshape(zb.shape), rb.reshape(count, width)
        for j in range(width):
            x_k, res = xb[:, j], rb[:, j]
            retry = ~(res <= tol)
            if j > 0 and bool(retry.any()):
                rows = retry.nonzero().squeeze(1)
                x_r, res_r = linearization.phi_inverse_residual(zb[rows, j], guess[rows])
                x_k, res = x_k.clone(), res.clone()
                x_k[rows], res[rows] = x_r, res_r
            bad = ~(res <= tol)
            if bool(bad.any()):
                unconverged += int(bad.sum())
                worst = max(worst, float(res[bad].nan_to_num(nan=math.inf).max()))
            x_hat[:, b0 + j] = x_k
            finite = torch.isfinite(x_k).all(dim=1, keepdim=True)
            guess = torch.where(finite, x_k, guess)
    return x_hat, unconverged, worst


def _adaptive(
    rhs: Callable[[float, Tensor], Tensor],
    y0: Tensor,
    times: np.ndarray,
    rtol: float,
    atol: float,
    restart: np.ndarray | None,
    per_sample: bool = False,
    on_interval: Callable[[int], None] | None = None,
) -> Tensor:
    """States (N, K, 2n) of ``y' = rhs(t, y)`` at ``times`` by DOP853; x reset to ``restart``
    if given.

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
            raise FlinnError(f"adaptive integration failed at t = {sol.t[-1]:.6g}: {sol.message}")
        steps = last - first
        values = torch.from_numpy(sol.y[:, 1:].copy()).reshape(count, width, steps)
        out[:, first + 1 : last + 1] = values.permute(0, 2, 1)
    return out


def _rk4_split(
    true_system: ControlAffineSystem,
    linearization: AnalyticLinearization,
    chain: _BlockChain,
    y0: Tensor,
    input_at: Callable[[int, float], Tensor],
    times: np.ndarray,
    substeps: int,
    restart: np.ndarray | None,
    offsets: Tensor,
) -> tuple[Tensor, Tensor]:
    """Fixed-step RK4 of the joint ``[x | z]`` ODE, states ``(N, K, n)`` each, in three passes.

    The joint right-hand side is ``(f(x) + G(x) u, chain(z, v(x + offset, u)))``: z never
    feeds back into x or v. So, per chunk of sample intervals: (1) RK4 on x alone, recording
    every stage's state and input; (2) v at all of them in a few large batched calls (the Lie
    derivatives' autograd cost is per call, not per state); (3) RK4 on z with those v. Each
    pass does the joint RK4's arithmetic on its own part of the state (RK4 is elementwise
    across the state), so the result is the joint integration's.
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
            if restart is not None:
                x = torch.from_numpy(restart[:, k]).clone()
            stages.interval = k
            t0, h = float(times[k]), float(times[k + 1] - times[k]) / substeps
            for s in range(substeps):
                x = rk4_step(stages, t0 + s * h, x, h)
            xs[:, k + 1] = x
        seen = torch.stack(stages.x) + offsets[:, stages.k].transpose(0, 1)  # (S, N, n)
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
    """``rhs(t, x) = f(x) + G(x) u`` that records each stage's state, input and interval."""

    def __init__(
        self, system: ControlAffineSystem, input_at: Callable[[int, float], Tensor]
    ) -> None:
        self.dynamics, self.input_at = system.dynamics, input_at
        self._key: tuple[int, float] = (-1, math.nan)
        self._u = torch.empty(0)
        self.interval = 0
        self.x: list[Tensor] = []
        self.u: list[Tensor] = []
        self.k: list[int] = []

    def __call__(self, t: float, x: Tensor) -> Tensor:
        key = (self.interval, t)
        if key != self._key:  # rk4_step asks twice for t + h/2: one evaluation
            self._key, self._u = key, self.input_at(self.interval, t)
        self.x.append(x)
        self.u.append(self._u)
        self.k.append(self.interval)
        return self.dynamics(x, self._u)
