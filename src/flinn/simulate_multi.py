"""Batched RK4 simulation of multi-input systems, and one independent multi-sine per input.

The multi-input counterpart of :mod:`flinn.simulate` and :mod:`flinn.generation`, with the
same RK4 (:func:`flinn.simulate.rk4_step`). Sample k is at ``k dt`` seconds; states are
``(N, K + 1, n)`` and inputs ``(N, K + 1, m)``, float64 numpy (the last input sample, at
``K dt``, drives nothing: it is logged as the single-input simulator logs it).

Two ways to hold the input inside a sampling period (``hold``):

* ``"zoh"`` (default): ``u(t) = u(k dt)`` on ``[k dt, (k + 1) dt)``, what a digital
  controller applies; the only choice for logged arrays;
* ``"signal"``: a continuous-time signal evaluated at every RK4 stage time, the convention of
  :func:`flinn.simulate.simulate` (and, for one input, the same floats).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .errors import ArgumentError
from .signals import InputSignal, MultiSine, MultiSineConfig, signal_from_metadata
from .simulate import (
    check_finite,
    measurement_noise,
    process_noise,
    rk4_step,
    sampling_periods,
)
from .systems.multi_input import MultiInputSystem

__all__ = [
    "HOLDS",
    "MultiInput",
    "MultiInputSimulation",
    "multi_sine_input",
    "simulate_multi",
    "simulate_multi_experiment",
]

#: The ways an input is held inside a sampling period (see the module docstring).
HOLDS = ("zoh", "signal")

#: ``u_fn(t)`` -> inputs (N, m) at time ``t`` seconds.
MultiInputFn = Callable[[float], Tensor]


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
class MultiInputSimulation:
    """Sampled trajectories of a multi-input system, numpy float64.

    Attributes:
        times: sample times ``k dt``, seconds, (K+1,).
        x: true states, (N, K+1, n).
        u: inputs at the sample times, (N, K+1, m).
        hold: how the input was held inside a period, one of :data:`HOLDS`.
        signal: the input that drove it, where it was a :class:`MultiInput`.
        x_measured: the states with measurement noise, (N, K+1, n); None without noise.
    """

    times: np.ndarray
    x: np.ndarray
    u: np.ndarray
    hold: str = "zoh"
    signal: MultiInput | None = None
    x_measured: np.ndarray | None = None

    @property
    def measured(self) -> np.ndarray:
        """What a logger records: :attr:`x_measured`, or :attr:`x` without noise."""
        return self.x if self.x_measured is None else self.x_measured

    @property
    def dt(self) -> float:
        """Sampling period, seconds."""
        return float(self.times[1] - self.times[0]) if len(self.times) > 1 else 0.0

    @property
    def trajectories(self) -> int:
        """Number of trajectories N."""
        return self.x.shape[0]


def _label(system: MultiInputSystem) -> str:
    return system.name or type(system).__name__


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ArgumentError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _initial(system: MultiInputSystem, x0: Tensor | np.ndarray) -> Tensor:
    x = torch.as_tensor(x0, dtype=torch.float64).detach()
    if x.ndim != 2 or x.shape[1] != system.n or x.shape[0] < 1:
        raise ArgumentError(
            f"x0 must have shape (N, {system.n}) for system {_label(system)!r}, "
            f"got {tuple(x.shape)}"
        )
    if not bool(torch.isfinite(x).all()):
        raise ArgumentError("x0 must be finite")
    return x.clone()


def _caller(u_fn: MultiInputFn, count: int, m: int) -> MultiInputFn:
    def call(t: float) -> Tensor:
        u = torch.as_tensor(u_fn(t), dtype=torch.float64)
        if u.shape != (count, m):
            raise ArgumentError(f"u_fn(t) must return shape ({count}, {m}), got {tuple(u.shape)}")
        return u

    return call


def simulate_multi(
    system: MultiInputSystem,
    x0: Tensor | np.ndarray,
    inputs: MultiInput | MultiInputFn | np.ndarray | Tensor,
    dt: float,
    steps: int | None = None,
    substeps: int = 10,
    hold: str = "zoh",
    process_noise_var: float = 0.0,
    seed: int = 0,
) -> MultiInputSimulation:
    """Integrate ``x' = f(x) + G(x) u`` with fixed-step RK4 over ``steps`` periods, batched.

    Process noise as :func:`flinn.simulate.simulate`: ``N(0, process_noise_var)`` added to
    every state component after each period, from the first of two streams spawned from
    ``SeedSequence(seed)`` (the second is :func:`simulate_multi_experiment`'s measurement
    noise).

    Args:
        system: the multi-input system.
        x0: initial states (N, n).
        inputs: a :class:`MultiInput` or any ``u_fn(t) -> (N, m)``; or logged inputs, an
            array (N, K+1, m) held per sample (``hold="zoh"`` only; ``steps`` defaults to K).
        dt: sampling period, seconds.
        steps: number of sampling periods K.
        substeps: RK4 steps of length ``dt / substeps`` inside each period.
        hold: ``"zoh"`` or ``"signal"``, see the module docstring.
        process_noise_var: variance per sample (state units squared), 0 for none.
        seed: seed of the noise.

    Raises:
        FloatingPointError: a trajectory became NaN or inf (names it and the time).
    """
    if hold not in HOLDS:
        raise ArgumentError(f"hold must be one of {HOLDS}, got {hold!r}")
    if isinstance(dt, bool) or not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ArgumentError(f"dt must be a positive number of seconds, got {dt!r}")
    substeps = _positive_int("substeps", substeps)
    x = _initial(system, x0)
    count, m = x.shape[0], system.m
    table: Tensor | None = None
    if isinstance(inputs, (np.ndarray, Tensor)):
        table = torch.as_tensor(inputs, dtype=torch.float64)
        if hold != "zoh":
            raise ArgumentError("logged input arrays are held per sample: hold must be 'zoh'")
        if table.ndim != 3 or table.shape[0] != count or table.shape[2] != m:
            raise ArgumentError(
                f"inputs must have shape ({count}, K+1, {m}), got {tuple(table.shape)}"
            )
        steps = table.shape[1] - 1 if steps is None else steps
        if table.shape[1] != _positive_int("steps", steps) + 1:
            raise ArgumentError(
                f"inputs hold {table.shape[1]} samples, not steps + 1 = {steps + 1}"
            )
        if not bool(torch.isfinite(table).all()):
            raise ArgumentError("inputs must be finite")
    elif not callable(inputs):
        raise ArgumentError("inputs must be a MultiInput, a callable u_fn(t) or an array")
    steps = _positive_int("steps", steps)
    u_fn = None if table is not None else _caller(inputs, count, m)  # type: ignore[arg-type]

    xs = torch.empty(count, steps + 1, system.n, dtype=torch.float64)
    us = torch.empty(count, steps + 1, m, dtype=torch.float64)
    xs[:, 0] = x
    kick = process_noise(process_noise_var, seed)
    h = dt / substeps
    dyn = system.dynamics
    with torch.inference_mode():
        for k in range(steps):
            t0 = k * dt
            u0 = table[:, k] if table is not None else u_fn(t0)
            us[:, k] = u0
            if hold == "zoh":
                for j in range(substeps):
                    x = rk4_step(lambda tt, xx, u=u0: dyn(xx, u), t0 + j * h, x, h)
            else:
                for j in range(substeps):
                    t = t0 + j * h
                    # As flinn.simulate: the input at the end of a sub-step starts the next.
                    stage = {t: u0, t + 0.5 * h: u_fn(t + 0.5 * h), t + h: u_fn(t + h)}
                    x = rk4_step(lambda tt, xx, stage=stage: dyn(xx, stage[tt]), t, x, h)
                    u0 = stage[t + h]
            if kick is not None:
                x = kick(x)
            xs[:, k + 1] = x
        us[:, steps] = table[:, steps] if table is not None else u_fn(steps * dt)
    check_finite(system, xs, dt)
    return MultiInputSimulation(
        times=np.arange(steps + 1) * float(dt),
        x=xs.numpy(),
        u=us.numpy(),
        hold=hold,
        signal=inputs if isinstance(inputs, MultiInput) else None,
    )


def simulate_multi_experiment(
    system: MultiInputSystem,
    trajectories: int | None = None,
    duration: float | None = None,
    rate: float | None = None,
    seed: int = 0,
    excitation: MultiSineConfig | None = None,
    substeps: int = 10,
    hold: str = "zoh",
    measurement_noise_var: float = 0.0,
    process_noise_var: float = 0.0,
) -> MultiInputSimulation:
    """``trajectories`` runs of ``duration`` s at ``rate`` Hz from random states and inputs.

    Unset sizes take ``system.paper``'s. Seeds as :func:`flinn.generation.simulate_experiment`:
    ``SeedSequence(seed).spawn(3)`` gives the initial-state, excitation and noise sub-seeds
    (measurement noise on :attr:`MultiInputSimulation.x_measured`, process noise as
    :func:`simulate_multi`); initial states are uniform on ``system.initial_box``,
    inputs :func:`multi_sine_input` on ``system.input_box``. For one input with the box
    ``(-1, 1)`` and ``hold="signal"`` (:class:`~flinn.systems.multi_input.AsMultiInput`) this
    is the single-input experiment of the same seed: the same states and inputs.
    """
    defaults = system.paper
    if defaults is None and None in (trajectories, duration, rate):
        raise ArgumentError(
            f"system {_label(system)!r} has no paper defaults: give trajectories, duration, rate"
        )
    trajectories = _positive_int(
        "trajectories", defaults.trajectories if trajectories is None else trajectories
    )
    duration = float(defaults.duration if duration is None else duration)
    rate = defaults.rate if rate is None else rate
    if isinstance(rate, bool) or not (
        isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0
    ):
        raise ArgumentError(f"rate must be a positive number of Hz, got {rate!r}")
    steps = sampling_periods(duration, 1.0 / rate)
    init_seq, excite_seq, noise_seq = np.random.SeedSequence(seed).spawn(3)
    noise_seed = int(noise_seq.generate_state(1)[0])
    gen = torch.Generator().manual_seed(int(init_seq.generate_state(1, np.uint64)[0]))
    x0 = system.sample_initial_states(trajectories, gen, dtype=torch.float64)
    signal = multi_sine_input(
        trajectories,
        steps / rate,
        system.input_box,
        excitation,
        seed=int(excite_seq.generate_state(1)[0]),
    )
    sim = simulate_multi(
        system,
        x0,
        signal,
        1.0 / rate,
        steps,
        substeps=substeps,
        hold=hold,
        process_noise_var=process_noise_var,
        seed=noise_seed,
    )
    measured = measurement_noise(sim.x, measurement_noise_var, noise_seed)
    return sim if measured is None else replace(sim, x_measured=measured)
