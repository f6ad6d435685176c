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

import numpy as np
import torch
from torch import Tensor

from .errors import ArgumentError
from .signals import InputSignal
from .systems.base import ControlAffineSystem

__all__ = [
    "Simulation",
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
    if not (math.isfinite(value) and value >= 0):
        raise ArgumentError(f"{name} must be a finite variance >= 0, got {value}")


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


def _check_finite(system: ControlAffineSystem, x: Tensor, dt: float) -> None:
    """Raise FloatingPointError naming the first trajectory (earliest time) that blew up."""
    bad = ~torch.isfinite(x).all(dim=2)  # (N, K+1)
    if not bool(bad.any()):
        return
    first = torch.where(bad.any(dim=1), bad.to(torch.int8).argmax(dim=1), bad.shape[1])
    traj = int(first.argmin())
    k = int(first[traj])
    raise FloatingPointError(
        f"system {_system_label(system)!r}: trajectory {traj} became non-finite (NaN/inf) at "
        f"t = {k * dt:.6g} s (sample {k}); {int(bad.any(dim=1).sum())} of {x.shape[0]} "
        "trajectories blew up"
    )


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

    ``after_period(k, x)`` may replace the state reached at sample k (process noise).
    """
    n_traj = x0.shape[0]
    xs = torch.empty(n_traj, steps + 1, x0.shape[1], dtype=torch.float64)
    us = torch.empty(n_traj, steps + 1, dtype=torch.float64)
    h = dt / substeps
    dyn = system.dynamics
    x = x0
    xs[:, 0] = x
    periods = range(steps)
    if progress:
        from tqdm import tqdm

        periods = tqdm(periods, desc=f"simulating {_system_label(system)}", file=sys.stderr)
    with torch.no_grad():
        for k in periods:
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
        us[:, steps] = _input(u_fn, steps * dt, n_traj)
    _check_finite(system, xs, dt)
    return xs, us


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
    _check_variance("process_noise_var", process_noise_var)
    x = _initial_states(system, x0)
    process_seq, measurement_seq = np.random.SeedSequence(seed).spawn(2)

    after_period = None
    if process_noise_var > 0:
        process_rng = np.random.default_rng(process_seq)
        std = math.sqrt(process_noise_var)

        def after_period(k: int, x: Tensor) -> Tensor:
            return x + torch.from_numpy(process_rng.normal(0.0, std, size=tuple(x.shape)))

    xs, us = _integrate(system, x, u_fn, dt, int(steps), int(substeps), after_period, progress)
    x_true = xs.numpy()
    if measurement_noise_var > 0:
        measurement_rng = np.random.default_rng(measurement_seq)
        x_measured = x_true + measurement_rng.normal(
            0.0, math.sqrt(measurement_noise_var), x_true.shape
        )
    else:
        x_measured = x_true.copy()
    return Simulation(
        times=np.arange(int(steps) + 1) * float(dt),
        x_true=x_true,
        x_measured=x_measured,
        u=us.numpy(),
    )
