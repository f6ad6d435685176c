"""Batched simulation of control-affine systems: fixed-step RK4, a SciPy reference, noise.

All trajectories of a batch are integrated together (one tensor operation per RK4 stage for
the whole batch). Sample k is at time ``k * dt`` seconds; trajectories have shape
``(N, K + 1, n)`` and inputs ``(N, K + 1)``, float64.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .errors import ArgumentError, SimulationDiverged
from .signals import InputSignal
from .systems.base import ControlAffineSystem

__all__ = [
    "Simulation",
    "check_finite",
    "measurement_noise",
    "process_noise",
    "rk4",
    "rk4_step",
    "sampling_periods",
    "simulate",
    "solve_reference",
]

InputFn = Callable[[float], Tensor]


@dataclass(frozen=True)
class Simulation:
    """Sampled trajectories of one batch, numpy float64.

    Attributes:
        times: sample times ``k * dt``, seconds, shape (K+1,).
        x_true: states including any process noise, shape (N, K+1, n).
        x_measured: ``x_true`` plus measurement noise, shape (N, K+1, n).
        u: inputs at the sample times, shape (N, K+1).
    """

    times: np.ndarray
    x_true: np.ndarray
    x_measured: np.ndarray
    u: np.ndarray

    @property
    def dt(self) -> float:
        """Sampling period, seconds."""
        return float(self.times[1] - self.times[0]) if len(self.times) > 1 else 0.0

    @property
    def trajectories(self) -> int:
        """Number of trajectories N."""
        return self.x_true.shape[0]


def _system_label(system: ControlAffineSystem) -> str:
    return getattr(system, "name", "") or type(system).__name__


def _check_positive_int(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ArgumentError(f"{name} must be a positive integer, got {value!r}")


def _check_dt(dt: float) -> None:
    if not (math.isfinite(dt) and dt > 0):
        raise ArgumentError(f"dt must be a positive number of seconds, got {dt}")


def _check_variance(name: str, value: float) -> None:
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not (number and math.isfinite(value) and value >= 0):
        raise ArgumentError(f"{name} must be a finite variance >= 0, got {value}")


def process_noise(variance: float, seed: int) -> Callable[[Tensor], Tensor] | None:
    """``x -> x + N(0, variance)`` (x (N, n)), drawn anew at each call from the first of two
    streams spawned from ``SeedSequence(seed)``; None for ``variance == 0``."""
    _check_variance("process_noise_var", variance)
    if variance <= 0:
        return None
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0])
    std = math.sqrt(variance)
    return lambda x: x + torch.from_numpy(rng.normal(0.0, std, size=tuple(x.shape)))


def measurement_noise(x_true: np.ndarray, variance: float, seed: int) -> np.ndarray | None:
    """``x_true`` plus ``N(0, variance)`` on every sample (one draw from the second stream of
    ``SeedSequence(seed)``); None for ``variance == 0``."""
    _check_variance("measurement_noise_var", variance)
    if variance <= 0:
        return None
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])
    return x_true + rng.normal(0.0, math.sqrt(variance), x_true.shape)


def _initial_states(system: ControlAffineSystem, x0: Tensor | np.ndarray) -> Tensor:
    x = torch.as_tensor(x0, dtype=torch.float64).detach()
    if x.ndim != 2 or x.shape[1] != system.n:
        raise ArgumentError(
            f"x0 must have shape (N, {system.n}) for system {_system_label(system)!r}, "
            f"got {tuple(x.shape)}"
        )
    if x.shape[0] < 1:
        raise ArgumentError("x0 must hold at least one initial state")
    if not bool(torch.isfinite(x).all()):
        raise ArgumentError("x0 must be finite")
    return x.clone()


def _input(u_fn: InputFn, t: float, count: int) -> Tensor:
    u = torch.as_tensor(u_fn(t), dtype=torch.float64)
    if u.shape != (count,):
        raise ArgumentError(f"u_fn(t) must return shape ({count},), got {tuple(u.shape)}")
    return u


def check_finite(system: Any, x: Tensor, dt: float) -> None:
    """Raise FloatingPointError naming the first trajectory (earliest time) that blew up;
    ``x`` is ``(N, K+1, n)``, ``dt`` in seconds, ``system`` any system with a name."""
    bad = ~torch.isfinite(x).all(dim=2)  # (N, K+1)
    if not bool(bad.any()):
        return
    first = torch.where(bad.any(dim=1), bad.to(torch.int8).argmax(dim=1), bad.shape[1])
    traj = int(first.argmin())
    k = int(first[traj])
    raise SimulationDiverged(
        f"system {_system_label(system)!r}: trajectory {traj} became non-finite (NaN/inf) at "
        f"t = {k * dt:.6g} s (sample {k}); {int(bad.any(dim=1).sum())} of {x.shape[0]} "
        "trajectories blew up"
    )


#: Batches up to this many trajectories take the scalar path when the system has a
#: ``scalar_dynamics`` twin: python floats cost ~0.1 us an operation where a torch operation
#: on a tiny tensor costs ~1.5 us, so one trajectory integrates 25-60x faster; one batched
#: torch operation per RK4 stage wins from about 32-48 trajectories on (benchmarks/RESULTS.md).
SCALAR_MAX_BATCH = 32
# Elements of the per-chunk input grid (trajectories x periods x sub-step times): 2 MiB.
_GRID_ELEMENTS = 1 << 18


def _defining_class(cls: type, name: str) -> type:
    return next(c for c in cls.__mro__ if name in c.__dict__)


def _scalar_twin(system: ControlAffineSystem) -> Callable | None:
    """``system.scalar_dynamics`` where it describes the same system as its torch methods.

    A built-in system may define ``scalar_dynamics(x: Sequence[float], u: float) ->
    tuple[float, ...]``, its ``f(x) + g(x) u`` for one state in python floats. A subclass that
    overrides ``f``, ``g`` or ``dynamics`` but not the twin must not use it.
    """
    twin = getattr(system, "scalar_dynamics", None)
    if twin is None:
        return None
    owner = _defining_class(type(system), "scalar_dynamics")
    for name in ("f", "g", "dynamics"):
        if not issubclass(owner, _defining_class(type(system), name)):
            return None
    return twin


def _grid_times(first: int, last: int, dt: float, substeps: int) -> np.ndarray:
    """Input times of periods ``first..last-1``, ``(periods, 2 substeps + 1)`` seconds.

    Row k holds ``t0 = k dt``, then per sub-step j (``t = t0 + j h``) ``t + h/2`` and
    ``t + h``: the times of RK4's stages, computed with the float operations of a
    sub-step-by-sub-step loop. The input at ``t + h`` also starts sub-step ``j + 1``.
    """
    h = dt / substeps
    t0 = np.arange(first, last, dtype=np.float64) * dt
    starts = t0[:, None] + np.arange(substeps, dtype=np.float64) * h  # (periods, substeps)
    times = np.empty((last - first, 2 * substeps + 1))
    times[:, 0] = t0
    times[:, 1::2] = starts + 0.5 * h
    times[:, 2::2] = starts + h
    return times


def _input_grid(u_fn: InputFn, times: np.ndarray, count: int) -> Tensor:
    """Inputs at ``times`` (P, S): ``(count, P, S)`` float64, one vectorized call for a signal."""
    if isinstance(u_fn, InputSignal):
        values = torch.as_tensor(u_fn.sample_at(times.reshape(-1)), dtype=torch.float64)
        if values.shape != (count, times.size):
            raise ArgumentError(
                f"u_fn(t) must return shape ({count},), got {tuple(values.shape[:1])}"
            )
        return values.reshape(count, *times.shape)
    flat = [_input(u_fn, float(t), count) for t in times.reshape(-1).tolist()]
    return torch.stack(flat, dim=1).reshape(count, *times.shape)


def _integrate(
    system: ControlAffineSystem,
    x0: Tensor,
    u_fn: InputFn,
    dt: float,
    steps: int,
    substeps: int,
    after_period: Callable[[int, Tensor], Tensor] | None = None,
    progress: bool = False,
) -> tuple[Tensor, Tensor]:
    """RK4 over ``steps`` periods; returns states (N, steps+1, n) and inputs (N, steps+1).

    ``after_period(k, x)`` may replace the state reached at sample k (process noise). A
    small batch of a system with a scalar twin integrates in python floats, its inputs
    evaluated for a chunk of periods in one call (:func:`_periods_scalar`); otherwise one
    batched torch operation per RK4 stage.
    """
    n_traj = x0.shape[0]
    xs = torch.empty(n_traj, steps + 1, x0.shape[1], dtype=torch.float64)
    us = torch.empty(n_traj, steps + 1, dtype=torch.float64)
    xs[:, 0] = x0
    twin = _scalar_twin(system) if n_traj <= SCALAR_MAX_BATCH else None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc=f"simulating {_system_label(system)}", file=sys.stderr)
    try:
        with torch.inference_mode():
            if twin is not None:
                chunk = max(1, _GRID_ELEMENTS // (n_traj * (2 * substeps + 1)))
                x = x0
                for first in range(0, steps, chunk):
                    last = min(steps, first + chunk)
                    grid = _input_grid(u_fn, _grid_times(first, last, dt, substeps), n_traj)
                    us[:, first:last] = grid[:, :, 0]
                    try:
                        x = _periods_scalar(twin, x, grid, first, dt / substeps, xs, after_period)
                    except (ValueError, OverflowError):  # python's math on an inf or NaN state
                        raise SimulationDiverged(
                            f"system {_system_label(system)!r}: a trajectory became non-finite "
                            f"(NaN/inf) between t = {first * dt:.6g} s and {last * dt:.6g} s"
                        ) from None
                    if bar is not None:
                        bar.update(last - first)
            else:
                _periods_torch(system, x0, u_fn, dt, steps, substeps, xs, us, after_period, bar)
            us[:, steps] = _input(u_fn, steps * dt, n_traj)
    finally:
        if bar is not None:  # before any error, so that it starts a line of its own
            bar.close()
    check_finite(system, xs, dt)
    return xs, us


def _periods_torch(
    system: ControlAffineSystem,
    x: Tensor,
    u_fn: InputFn,
    dt: float,
    steps: int,
    substeps: int,
    xs: Tensor,
    us: Tensor,
    after_period: Callable[[int, Tensor], Tensor] | None,
    bar: Any,
) -> None:
    """Batched RK4, one torch operation per stage for the whole batch; fills ``xs``, ``us``."""
    n_traj = x.shape[0]
    h = dt / substeps
    dyn = system.dynamics
    for k in range(steps):
        t0 = k * dt
        u0 = _input(u_fn, t0, n_traj)
        us[:, k] = u0
        for j in range(substeps):
            t = t0 + j * h
            # u at the end of a sub-step is u at the start of the next: two input
            # evaluations per sub-step instead of four.
            inputs = {t: u0, t + 0.5 * h: u_fn(t + 0.5 * h), t + h: u_fn(t + h)}
            x = rk4_step(lambda tt, xx, inputs=inputs: dyn(xx, inputs[tt]), t, x, h)
            u0 = inputs[t + h]
        if after_period is not None:
            x = after_period(k + 1, x)
        xs[:, k + 1] = x
        if bar is not None:
            bar.update(1)


def _periods_scalar(
    twin: Callable,
    x: Tensor,
    grid: Tensor,
    first: int,
    h: float,
    xs: Tensor,
    after_period: Callable[[int, Tensor], Tensor] | None,
) -> Tensor:
    """:func:`_periods_torch` for a few trajectories, one at a time in python floats.

    The arithmetic is :func:`rk4_step`'s, operation for operation; only the libm of the
    elementary functions and the rounding of fused multiply-adds can differ (the last bit).
    """
    half, sixth = 0.5 * h, h / 6.0
    substeps = grid.shape[2] // 2
    states = x.tolist()
    rows = grid.tolist()  # (N, P, S) nested lists
    out = xs.numpy()
    periods = grid.shape[1]
    # Without process noise every trajectory runs through the chunk on its own.
    span = 1 if after_period is not None else periods
    for p0 in range(0, periods, span):
        for i, y in enumerate(states):
            traj, period_rows = out[i], rows[i]
            for p in range(p0, p0 + span):
                u = period_rows[p]
                for j in range(substeps):
                    u0, um, u1 = u[2 * j], u[2 * j + 1], u[2 * j + 2]
                    k1 = twin(y, u0)
                    k2 = twin([a + half * b for a, b in zip(y, k1, strict=True)], um)
                    k3 = twin([a + half * b for a, b in zip(y, k2, strict=True)], um)
                    k4 = twin([a + h * b for a, b in zip(y, k3, strict=True)], u1)
                    y = [
                        a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                        for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4, strict=True)
                    ]
                traj[first + p + 1] = y
            states[i] = y
        if after_period is not None:
            k = first + p0 + 1
            noisy = after_period(k, torch.tensor(states, dtype=torch.float64))
            out[:, k] = noisy.numpy()
            states = noisy.tolist()
    return torch.tensor(states, dtype=torch.float64)


def sampling_periods(duration: float, dt: float) -> int:
    """The number of sampling periods ``dt`` (s) in ``duration`` (s), which must be whole."""
    if isinstance(dt, bool) or not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ArgumentError(f"dt must be a positive sampling period in seconds, got {dt!r}")
    if isinstance(duration, bool) or not (
        isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0
    ):
        raise ArgumentError(f"duration must be a positive number of seconds, got {duration!r}")
    steps = round(duration / dt)
    if steps < 1 or abs(duration / dt - steps) > 1e-9 * max(1, steps):
        raise ArgumentError(
            f"duration {duration} s is not a whole number of sampling periods dt = {dt:g} s"
        )
    return steps


def rk4_step(rhs: Callable[[float, Tensor], Tensor], t: float, y: Tensor, h: float) -> Tensor:
    """One classic fourth-order Runge-Kutta step of ``y' = rhs(t, y)`` from ``t`` to ``t + h``.

    The package's one RK4: the simulator, the analytic baseline and the closed loop all call
    it. ``rhs`` is evaluated at ``t``, twice at ``t + 0.5 * h`` and at ``t + h`` (written so,
    which lets a caller key cached inputs by those times); ``y`` is any batched tensor.
    """
    k1 = rhs(t, y)
    k2 = rhs(t + 0.5 * h, torch.add(y, k1, alpha=0.5 * h))
    k3 = rhs(t + 0.5 * h, torch.add(y, k2, alpha=0.5 * h))
    k4 = rhs(t + h, torch.add(y, k3, alpha=h))
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4(
    system: ControlAffineSystem,
    x0: Tensor | np.ndarray,
    u_fn: InputFn,
    dt: float,
    steps: int,
    substeps: int = 10,
) -> Tensor:
    """Integrate ``x' = f(x) + g(x) u_fn(t)`` with fixed-step classic RK4, batched.

    Args:
        system: the control-affine system.
        x0: initial states, (N, n).
        u_fn: ``u_fn(t)`` -> inputs (N,) at time ``t`` seconds, evaluated between samples.
        dt: sampling period, seconds.
        steps: number of sampling periods K.
        substeps: RK4 steps of length ``dt / substeps`` inside each period.

    Returns:
        States at ``k * dt``, float64 tensor (N, K+1, n).

    Raises:
        FloatingPointError: a trajectory became NaN or inf (names it and the time).
    """
    _check_dt(dt)
    _check_positive_int("steps", steps)
    _check_positive_int("substeps", substeps)
    x = _initial_states(system, x0)
    xs, _ = _integrate(system, x, u_fn, dt, int(steps), int(substeps))
    return xs


def solve_reference(
    system: ControlAffineSystem,
    x0: Tensor | np.ndarray,
    u_fn: InputFn,
    times: np.ndarray,
    rtol: float = 1e-10,
    atol: float = 1e-12,
    method: str = "DOP853",
    breakpoints: Sequence[float] | np.ndarray | None = None,
) -> np.ndarray:
    """Accurate reference solution with SciPy ``solve_ivp``, one trajectory at a time (slow).

    The integration is restarted at every breakpoint of the input (where ``u`` or its slope
    jumps): an adaptive step-size controller steps over such a kink with an error far above
    its tolerance (on C2 at rtol 1e-10, 3e-6 instead of 2e-9 for the multi-sine's kinks).

    Args:
        x0: initial states (N, n) at ``times[0]``.
        u_fn: as in :func:`rk4`; for trajectory i its entry ``u_fn(t)[i]`` is used.
        times: increasing output times (K,), seconds.
        rtol, atol, method: passed to ``solve_ivp``.
        breakpoints: times (seconds) to restart at; ``None`` takes ``u_fn.breakpoints`` when
            ``u_fn`` is an :class:`~flinn.signals.InputSignal`, else none.

    Returns:
        States at ``times``, numpy float64 (N, K, n).

    Raises:
        RuntimeError: ``solve_ivp`` failed (names the system, trajectory and reason).
    """
    from scipy.integrate import solve_ivp

    x = _initial_states(system, x0)
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or len(times) < 1 or (np.diff(times) <= 0).any():
        raise ArgumentError("times must be a non-empty, strictly increasing 1-D array")
    if breakpoints is None:
        breakpoints = u_fn.breakpoints if isinstance(u_fn, InputSignal) else ()
    inner = np.asarray(breakpoints, dtype=np.float64).ravel()
    inner = inner[(inner > times[0]) & (inner < times[-1])]
    edges = np.unique(np.concatenate([times[:1], inner, times[-1:]]))
    n_traj, n = x.shape
    out = np.empty((n_traj, len(times), n))
    out[:, 0] = x.numpy()
    for i in range(n_traj):

        def rhs(t: float, y: np.ndarray, i: int = i) -> np.ndarray:
            u = _input(u_fn, t, n_traj)[i : i + 1]
            with torch.no_grad():
                return system.dynamics(torch.from_numpy(y).reshape(1, n), u)[0].numpy()

        y = x[i].numpy()
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            inside = (times > lo) & (times <= hi)
            ev = np.union1d(times[inside], [hi])
            sol = solve_ivp(rhs, (lo, hi), y, method=method, t_eval=ev, rtol=rtol, atol=atol)
            if not sol.success or sol.y.shape[1] != len(ev):
                last = sol.t[-1] if len(sol.t) else lo
                raise RuntimeError(
                    f"solve_ivp ({method}) failed on system {_system_label(system)!r}, "
                    f"trajectory {i}, near t = {last:.6g} s: {sol.message}"
                )
            out[i, inside] = sol.y.T[np.searchsorted(ev, times[inside])]
            y = sol.y[:, -1]
    return out


def simulate(
    system: ControlAffineSystem,
    x0: Tensor | np.ndarray,
    u_fn: InputFn,
    dt: float,
    steps: int,
    substeps: int = 10,
    measurement_noise_var: float = 0.0,
    process_noise_var: float = 0.0,
    seed: int = 0,
    progress: bool = False,
) -> Simulation:
    """Simulate a batch with RK4 and add noise.

    Process noise is discrete-time and additive: after integrating each sampling period,
    ``N(0, process_noise_var)`` is added independently to every state component (variance per
    sample, state units squared), and the next period starts from the perturbed state.
    Measurement noise ``N(0, measurement_noise_var)`` is added to every sample of ``x_true``
    (including k = 0) to give ``x_measured``.

    The noise comes from ``numpy.random.default_rng`` on two streams spawned from
    ``SeedSequence(seed)``: process noise (drawn period by period, (N, n) each) and
    measurement noise (one (N, K+1, n) draw), so enabling one does not change the other.

    Args: as in :func:`rk4`, plus the two variances, ``seed`` and ``progress`` (a tqdm bar over
    sampling periods on stderr).
    """
    _check_dt(dt)
    _check_positive_int("steps", steps)
    _check_positive_int("substeps", substeps)
    _check_variance("measurement_noise_var", measurement_noise_var)
    x = _initial_states(system, x0)
    kick = process_noise(process_noise_var, seed)
    after_period = None if kick is None else (lambda k, x: kick(x))
    xs, us = _integrate(system, x, u_fn, dt, int(steps), int(substeps), after_period, progress)
    x_true = xs.numpy()
    noisy = measurement_noise(x_true, measurement_noise_var, seed)
    x_measured = x_true.copy() if noisy is None else noisy
    return Simulation(
        times=np.arange(int(steps) + 1) * float(dt),
        x_true=x_true,
        x_measured=x_measured,
        u=us.numpy(),
    )
