"""Batched simulation of control-affine systems: fixed-step RK4, a SciPy reference, noise.

All trajectories of a batch are integrated together (one tensor operation per RK4 stage for
the whole batch). Sample k is at time ``k * dt`` seconds; trajectories have shape
``(N, K + 1, n)`` and inputs ``(N, K + 1, m)``, float64; a single-input system's inputs are
``(N, K + 1)`` on the way out (the public m = 1 shape), and ``u_fn(t)`` may return ``(N,)``.
The last input sample, at ``K dt``, drives nothing: it is logged.

Two ways to hold the input inside a sampling period (``hold``):

* ``"signal"``: a continuous-time signal evaluated at every RK4 stage time (the paper's
  convention, and the default for a signal driving one input);
* ``"zoh"``: ``u(t) = u(k dt)`` on ``[k dt, (k + 1) dt)``, what a digital controller applies;
  the only choice for logged arrays, and the default for them and for m >= 2 inputs.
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
from .signals import InputSignal, MultiSine, MultiSineConfig, signal_from_metadata
from .systems.base import ControlAffineSystem

__all__ = [
    "HOLDS",
    "MultiInput",
    "Simulation",
    "check_finite",
    "measurement_noise",
    "multi_sine_input",
    "process_noise",
    "rk4",
    "rk4_step",
    "sampling_periods",
    "simulate",
    "solve_reference",
]

#: ``u_fn(t)`` -> inputs (N, m) (or (N,) for one input) at time ``t`` seconds.
InputFn = Callable[[float], Tensor]

#: The ways an input is held inside a sampling period (see the module docstring).
HOLDS = ("zoh", "signal")


class MultiInput:
    """``m`` scalar input signals of one batch, one per input: ``u_j = offset_j + scale_j s_j``.

    ``signals`` are :class:`~flinn.signals.InputSignal` s of the same ``count`` (``s_j(t)``,
    (count,)); ``offset`` and ``scale`` (length m, input units; default 0 and 1) map each to
    its input's range. ``u(t)`` is (count, m), ``sample_at(times)`` (count, K, m).
    """

    kind = "multi-input"

    def __init__(
        self,
        signals: Sequence[InputSignal],
        offset: Sequence[float] | None = None,
        scale: Sequence[float] | None = None,
    ) -> None:
        signals = list(signals)
        if not signals or not all(isinstance(s, InputSignal) for s in signals):
            raise ArgumentError("signals must be a non-empty sequence of InputSignal")
        counts = {s.count for s in signals}
        if len(counts) != 1:
            raise ArgumentError(f"signals must share one count, got counts {sorted(counts)}")
        m = len(signals)
        offset = [0.0] * m if offset is None else [float(v) for v in offset]
        scale = [1.0] * m if scale is None else [float(v) for v in scale]
        if len(offset) != m or len(scale) != m:
            raise ArgumentError(f"offset and scale must each hold {m} values, one per signal")
        if not all(math.isfinite(v) for v in offset + scale):
            raise ArgumentError("offset and scale must be finite")
        self.signals = signals
        self.count = signals[0].count
        self.offset = torch.tensor(offset, dtype=torch.float64)
        self.scale = torch.tensor(scale, dtype=torch.float64)

    @property
    def m(self) -> int:
        """Number of inputs."""
        return len(self.signals)

    def __call__(self, t: float) -> Tensor:
        """Inputs at time ``t`` seconds, (count, m) float64."""
        s = torch.stack([torch.as_tensor(sig(t), dtype=torch.float64) for sig in self.signals], 1)
        return self.offset + self.scale * s

    def sample_at(self, times: Sequence[float] | np.ndarray | Tensor) -> Tensor:
        """Inputs at 1-D ``times`` (K,) seconds, (count, K, m) float64, vectorized."""
        s = torch.stack([sig.sample_at(times) for sig in self.signals], dim=-1)
        return self.offset + self.scale * s

    @property
    def breakpoints(self) -> np.ndarray:
        """The union of the signals' breakpoints, sorted (seconds)."""
        return np.unique(np.concatenate([np.asarray(s.breakpoints) for s in self.signals]))

    def to_metadata(self) -> dict[str, Any]:
        """A JSON-able description that :meth:`from_metadata` rebuilds exactly."""
        return {
            "kind": self.kind,
            "signals": [s.to_metadata() for s in self.signals],
            "offset": self.offset.tolist(),
            "scale": self.scale.tolist(),
        }

    @classmethod
    def from_metadata(cls, meta: dict[str, Any]) -> MultiInput:
        """Rebuild the input described by :meth:`to_metadata`."""
        if meta.get("kind") != cls.kind:
            raise ArgumentError(f"metadata describes a {meta.get('kind')!r}, not {cls.kind!r}")
        signals = [signal_from_metadata(s) for s in meta["signals"]]
        return cls(signals, meta["offset"], meta["scale"])

    def __repr__(self) -> str:
        return f"MultiInput(count={self.count}, m={self.m}, signals={self.signals!r})"


def _per_input_seed(seed: int, j: int) -> int:
    """Input 0 uses ``seed`` itself (so one input is :mod:`flinn.generation`'s draw); input
    ``j >= 1`` the first word of ``SeedSequence([seed, j])``, an independent stream."""
    if j == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), j]).generate_state(1)[0])


def multi_sine_input(
    count: int,
    duration: float,
    box: tuple[Sequence[float], Sequence[float]],
    config: MultiSineConfig | None = None,
    seed: int = 0,
) -> MultiInput:
    """One independent paper multi-sine per input, mapped to ``box``, over ``[0, duration]``.

    ``box = (low, high)``, each of length m (a system's :attr:`input_box`): input ``j`` is
    ``u_j = (low_j + high_j) / 2 + (high_j - low_j) / 2 * s_j(t)`` where ``s_j`` is
    :meth:`MultiSine.sample(count, duration, config, seed_j) <flinn.signals.MultiSine.sample>`.
    So the box is one unit of the paper's excitation, not a bound: with the default config
    (three sines of amplitude ``N(1, 1)``) ``s`` has a standard deviation near 1.7; a config
    whose amplitudes sum to at most 1 (``amplitude_std = 0``, ``amplitude_mean = 1 /
    n_sines``) keeps ``u`` inside the box. ``seed_0 = seed``; ``seed_j`` for ``j >= 1`` is
    the first word of ``numpy.random.SeedSequence([seed, j])``.
    """
    low = [float(v) for v in box[0]]
    high = [float(v) for v in box[1]]
    if len(low) != len(high) or not low:
        raise ArgumentError(f"box must be (low, high) of one equal length >= 1, got {box!r}")
    if not all(
        math.isfinite(a) and math.isfinite(b) and a < b for a, b in zip(low, high, strict=True)
    ):
        raise ArgumentError(f"box bounds must be finite with low < high, got {box!r}")
    config = config or MultiSineConfig()
    signals = [
        MultiSine.sample(count, duration, config, seed=_per_input_seed(seed, j))
        for j in range(len(low))
    ]
    centre = [(a + b) / 2 for a, b in zip(low, high, strict=True)]
    half = [(b - a) / 2 for a, b in zip(low, high, strict=True)]
    return MultiInput(signals, centre, half)


@dataclass(frozen=True)
class Simulation:
    """Sampled trajectories of one batch, numpy float64.

    Attributes:
        times: sample times ``k * dt``, seconds, shape (K+1,).
        x_true: states including any process noise, shape (N, K+1, n).
        x_measured: ``x_true`` plus measurement noise, shape (N, K+1, n).
        u: inputs at the sample times, shape (N, K+1, m), or (N, K+1) for one input.
        hold: how the input was held inside a period, one of :data:`HOLDS`.
        signal: the input that drove it, where it was an :class:`~flinn.signals.InputSignal`
            or a :class:`MultiInput`.
    """

    times: np.ndarray
    x_true: np.ndarray
    x_measured: np.ndarray
    u: np.ndarray
    hold: str = "signal"
    signal: InputSignal | MultiInput | None = None

    @property
    def x(self) -> np.ndarray:
        """The true states, :attr:`x_true`."""
        return self.x_true

    @property
    def measured(self) -> np.ndarray:
        """What a logger records, :attr:`x_measured`."""
        return self.x_measured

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


def _check_positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ArgumentError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _check_dt(dt: float) -> None:
    if isinstance(dt, bool) or not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ArgumentError(f"dt must be a positive number of seconds, got {dt!r}")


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


def _float64(values: Tensor | np.ndarray) -> Tensor:
    """``values`` as a float64 tensor; a read-only numpy array (a :class:`~flinn.data.Dataset`'s)
    is copied first, which torch would otherwise warn about."""
    if isinstance(values, np.ndarray) and not values.flags.writeable:
        values = values.copy()
    return torch.as_tensor(values, dtype=torch.float64)


def _initial_states(system: ControlAffineSystem, x0: Tensor | np.ndarray) -> Tensor:
    x = _float64(x0).detach()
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


class _Inputs:
    """A batch's input, normalised once on entry: ``at(k, t)`` is (N, m) during period k.

    ``inputs`` is a callable ``u_fn(t)`` ((N, m), or (N,) for one input), such as an
    :class:`~flinn.signals.InputSignal` or a :class:`MultiInput`, or logged inputs, an
    array (N, K+1, m) (or (N, K+1) for one input) held per sample.
    """

    def __init__(self, inputs: Any, count: int, m: int) -> None:
        self.count, self.m = count, m
        self.table: Tensor | None = None
        self.fn: InputFn | None = None
        if isinstance(inputs, (np.ndarray, Tensor)):
            table = _float64(inputs)
            if table.ndim == 2 and m == 1:
                table = table.unsqueeze(-1)
            if table.ndim != 3 or table.shape[0] != count or table.shape[2] != m:
                raise ArgumentError(
                    f"inputs must have shape ({count}, K+1, {m}), got {tuple(inputs.shape)}"
                )
            if not bool(torch.isfinite(table).all()):
                raise ArgumentError("inputs must be finite")
            self.table = table
        elif callable(inputs):
            self.fn = inputs
        else:
            raise ArgumentError("inputs must be a MultiInput, a callable u_fn(t) or an array")

    def at(self, k: int, t: float) -> Tensor:
        """The input during period ``k`` at time ``t`` seconds, (N, m) float64."""
        if self.table is not None:
            return self.table[:, k]
        u = torch.as_tensor(self.fn(t), dtype=torch.float64)  # type: ignore[misc]
        if self.m == 1 and u.shape == (self.count,):
            return u.unsqueeze(-1)
        if u.shape != (self.count, self.m):
            raise ArgumentError(f"u_fn(t) must return shape {self.shape}, got {tuple(u.shape)}")
        return u

    @property
    def shape(self) -> str:
        """The shape ``u_fn(t)`` must have, as text: (N, m), or (N,) for one input."""
        return f"({self.count},)" if self.m == 1 else f"({self.count}, {self.m})"

    def grid(self, first: int, last: int, dt: float, substeps: int, hold: str) -> Tensor:
        """Inputs at the RK4 stage times of periods ``first..last-1`` (:func:`_grid_times`),
        ``(N, periods, 2 substeps + 1, m)``; one vectorized call for a signal."""
        width = 2 * substeps + 1
        if hold == "zoh":
            held = torch.stack([self.at(k, k * dt) for k in range(first, last)], dim=1)
            return held[:, :, None].expand(-1, -1, width, -1)
        times = _grid_times(first, last, dt, substeps)
        if isinstance(self.fn, (InputSignal, MultiInput)):
            values = torch.as_tensor(self.fn.sample_at(times.reshape(-1)), dtype=torch.float64)
            if values.shape[0] != self.count or values.numel() != self.count * times.size * self.m:
                got = (
                    tuple(values.shape[:1])
                    if values.ndim == 2
                    else (values.shape[0], values.shape[-1])
                )
                raise ArgumentError(f"u_fn(t) must return shape {self.shape}, got {got}")
            return values.reshape(self.count, *times.shape, self.m)
        flat = [self.at(first, float(t)) for t in times.reshape(-1).tolist()]
        return torch.stack(flat, dim=1).reshape(self.count, *times.shape, self.m)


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
    overrides ``f``, ``g``, ``G`` or ``dynamics`` but not the twin must not use it.
    """
    twin = getattr(system, "scalar_dynamics", None)
    if twin is None:
        return None
    owner = _defining_class(type(system), "scalar_dynamics")
    for name in ("f", "g", "G", "dynamics"):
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


def _integrate(
    system: ControlAffineSystem,
    x0: Tensor,
    inputs: _Inputs,
    dt: float,
    steps: int,
    substeps: int,
    hold: str,
    after_period: Callable[[int, Tensor], Tensor] | None = None,
    progress: bool = False,
) -> tuple[Tensor, Tensor]:
    """RK4 over ``steps`` periods; returns states (N, steps+1, n) and inputs (N, steps+1, m).

    ``after_period(k, x)`` may replace the state reached at sample k (process noise). A
    small batch of a single-input system with a scalar twin integrates in python floats, its
    inputs evaluated for a chunk of periods in one call (:func:`_periods_scalar`); otherwise
    one batched torch operation per RK4 stage.
    """
    n_traj = x0.shape[0]
    xs = torch.empty(n_traj, steps + 1, x0.shape[1], dtype=torch.float64)
    us = torch.empty(n_traj, steps + 1, system.m, dtype=torch.float64)
    xs[:, 0] = x0
    twin = _scalar_twin(system) if n_traj <= SCALAR_MAX_BATCH and system.m == 1 else None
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
                    grid = inputs.grid(first, last, dt, substeps, hold)[..., 0]
                    us[:, first:last, 0] = grid[:, :, 0]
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
                _periods_torch(
                    system, x0, inputs, dt, steps, substeps, hold, xs, us, after_period, bar
                )
            us[:, steps] = inputs.at(steps, steps * dt)
    finally:
        if bar is not None:  # before any error, so that it starts a line of its own
            bar.close()
    check_finite(system, xs, dt)
    return xs, us


def _periods_torch(
    system: ControlAffineSystem,
    x: Tensor,
    inputs: _Inputs,
    dt: float,
    steps: int,
    substeps: int,
    hold: str,
    xs: Tensor,
    us: Tensor,
    after_period: Callable[[int, Tensor], Tensor] | None,
    bar: Any,
) -> None:
    """Batched RK4, one torch operation per stage for the whole batch; fills ``xs``, ``us``."""
    h = dt / substeps
    dyn = system.dynamics
    for k in range(steps):
        t0 = k * dt
        u0 = inputs.at(k, t0)
        us[:, k] = u0
        for j in range(substeps):
            t = t0 + j * h
            if hold == "zoh":
                x = rk4_step(lambda tt, xx, u=u0: dyn(xx, u), t, x, h)
                continue
            # u at the end of a sub-step is u at the start of the next: two input
            # evaluations per sub-step instead of four.
            stage = {t: u0, t + 0.5 * h: inputs.at(k, t + 0.5 * h), t + h: inputs.at(k, t + h)}
            x = rk4_step(lambda tt, xx, stage=stage: dyn(xx, stage[tt]), t, x, h)
            u0 = stage[t + h]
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


def _hold(system: ControlAffineSystem, hold: str | None, inputs: _Inputs) -> str:
    """``hold``, or the default: ``"zoh"`` for logged inputs and for m >= 2 inputs,
    ``"signal"`` for a signal driving one input (the paper's convention, what every
    single-input dataset was made with)."""
    if hold is None:
        return "signal" if system.m == 1 and inputs.table is None else "zoh"
    if hold not in HOLDS:
        raise ArgumentError(f"hold must be one of {HOLDS}, got {hold!r}")
    return hold


def _steps(inputs: _Inputs, steps: int | None, hold: str) -> int:
    """The number of periods: ``steps``, or the length of a logged input table."""
    if inputs.table is None:
        return _check_positive_int("steps", steps)
    if hold != "zoh":
        raise ArgumentError("logged input arrays are held per sample: hold must be 'zoh'")
    samples = inputs.table.shape[1]
    steps = samples - 1 if steps is None else steps
    if samples != _check_positive_int("steps", steps) + 1:
        raise ArgumentError(f"inputs hold {samples} samples, not steps + 1 = {steps + 1}")
    return int(steps)


def rk4(
    system: ControlAffineSystem,
    x0: Tensor | np.ndarray,
    u_fn: InputFn | np.ndarray | Tensor,
    dt: float,
    steps: int | None = None,
    substeps: int = 10,
    hold: str | None = None,
) -> Tensor:
    """Integrate ``x' = f(x) + G(x) u`` with fixed-step classic RK4, batched.

    Args:
        system: the control-affine system.
        x0: initial states, (N, n).
        u_fn: ``u_fn(t)`` -> inputs (N, m) (or (N,) for one input) at time ``t`` seconds,
            evaluated between samples; or logged inputs (N, K+1, m) held per sample.
        dt: sampling period, seconds.
        steps: number of sampling periods K (default: a logged array's K).
        substeps: RK4 steps of length ``dt / substeps`` inside each period.
        hold: ``"signal"`` or ``"zoh"`` (see the module docstring); default ``"zoh"`` for
            logged inputs and m >= 2 inputs, ``"signal"`` for one input.

    Returns:
        States at ``k * dt``, float64 tensor (N, K+1, n).

    Raises:
        FloatingPointError: a trajectory became NaN or inf (names it and the time).
    """
    _check_dt(dt)
    x = _initial_states(system, x0)
    inputs = _Inputs(u_fn, x.shape[0], system.m)
    hold = _hold(system, hold, inputs)
    steps = _steps(inputs, steps, hold)
    substeps = _check_positive_int("substeps", substeps)
    xs, _ = _integrate(system, x, inputs, dt, steps, substeps, hold)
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
        u_fn: as in :func:`rk4` (a callable); for trajectory i its row ``u_fn(t)[i]``.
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
    inputs = _Inputs(u_fn, n_traj, system.m)
    out = np.empty((n_traj, len(times), n))
    out[:, 0] = x.numpy()
    for i in range(n_traj):

        def rhs(t: float, y: np.ndarray, i: int = i) -> np.ndarray:
            u = inputs.at(0, t)[i : i + 1]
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
    u_fn: InputFn | MultiInput | np.ndarray | Tensor,
    dt: float,
    steps: int | None = None,
    substeps: int = 10,
    measurement_noise_var: float = 0.0,
    process_noise_var: float = 0.0,
    seed: int = 0,
    progress: bool = False,
    *,
    hold: str | None = None,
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
    sampling periods on stderr). ``Simulation.u`` is (N, K+1) for a single-input system.
    """
    _check_dt(dt)
    substeps = _check_positive_int("substeps", substeps)
    _check_variance("measurement_noise_var", measurement_noise_var)
    x = _initial_states(system, x0)
    inputs = _Inputs(u_fn, x.shape[0], system.m)
    hold = _hold(system, hold, inputs)
    steps = _steps(inputs, steps, hold)
    kick = process_noise(process_noise_var, seed)
    after_period = None if kick is None else (lambda k, x: kick(x))
    xs, us = _integrate(system, x, inputs, dt, steps, substeps, hold, after_period, progress)
    x_true = xs.numpy()
    noisy = measurement_noise(x_true, measurement_noise_var, seed)
    return Simulation(
        times=np.arange(steps + 1) * float(dt),
        x_true=x_true,
        x_measured=x_true.copy() if noisy is None else noisy,
        u=us.numpy()[..., 0] if system.m == 1 else us.numpy(),
        hold=hold,
        signal=u_fn if isinstance(u_fn, (InputSignal, MultiInput)) else None,
    )
