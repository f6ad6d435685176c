"""Excitation inputs: the paper's filtered multi-sine, constant inputs and logged samples.

Every signal is a batch of ``count`` scalar inputs with one call interface:

* ``signal(t)`` for a python float (or 0-d tensor) ``t`` in seconds returns a float64 tensor of
  shape ``(count,)``, the ``u_fn(t)`` that :mod:`flinn.simulate` integrates with;
* ``signal.sample_at(times)`` for a 1-D array of times returns a float64 tensor
  ``(count, K)`` in one vectorized call;
* ``signal.to_metadata()`` returns a JSON-able dict from which :func:`signal_from_metadata`
  (or the class's ``from_metadata``) rebuilds the signal.
"""

from __future__ import annotations

import abc
import bisect
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from .errors import ArgumentError

__all__ = [
    "ConstantInput",
    "InputSignal",
    "MultiSine",
    "MultiSineConfig",
    "SampledInput",
    "signal_from_metadata",
]

# Elements of the (times, count, sines) work array per chunk in ``sample_at``: bounds memory
# (32 MiB of float64) when a long grid is evaluated for thousands of signals.
_CHUNK_ELEMENTS = 1 << 22


def _as_time(t: float | Tensor) -> float:
    """A python float from a float or a 0-d tensor (seconds)."""
    if isinstance(t, Tensor):
        if t.numel() != 1:
            raise ArgumentError(f"t must be a scalar time, got a tensor of shape {tuple(t.shape)}")
        return float(t.item())
    return float(t)


def _as_times(times: Sequence[float] | np.ndarray | Tensor) -> np.ndarray:
    """A 1-D float64 numpy array of times (seconds)."""
    if isinstance(times, Tensor):
        times = times.detach().cpu().numpy()
    arr = np.asarray(times, dtype=np.float64)
    if arr.ndim != 1:
        raise ArgumentError(f"times must be 1-D, got shape {arr.shape}")
    return arr


class InputSignal(abc.ABC):
    """A batch of ``count`` scalar input signals ``u(t)``, float64."""

    #: The ``kind`` field of :meth:`to_metadata`, used by :func:`signal_from_metadata`.
    kind: ClassVar[str] = ""

    count: int

    @abc.abstractmethod
    def __call__(self, t: float | Tensor) -> Tensor:
        """Inputs at time ``t`` (seconds), float64 tensor of shape ``(count,)``."""

    @abc.abstractmethod
    def sample_at(self, times: Sequence[float] | np.ndarray | Tensor) -> Tensor:
        """Inputs at 1-D ``times`` (K,) (seconds), float64 tensor of shape ``(count, K)``."""

    @abc.abstractmethod
    def to_metadata(self) -> dict[str, Any]:
        """A JSON-able description from which ``from_metadata`` rebuilds this signal."""

    @property
    def breakpoints(self) -> np.ndarray:
        """Times (seconds) where ``u`` or one of its derivatives jumps, sorted (B,).

        An adaptive integrator should stop and restart there (:func:`flinn.simulate.
        solve_reference` does); empty for a smooth signal.
        """
        return np.empty(0)

    def max_abs(self, duration: float, step: float = 1e-3) -> float:
        """Largest ``|u|`` over all signals on the grid ``0, step, ..., duration`` (and at
        ``duration``); used to bound the input, e.g. for the paper's eps3."""
        if step <= 0:
            raise ArgumentError(f"step must be positive, got {step}")
        grid = np.append(np.arange(0.0, duration, step), duration)
        return float(self.sample_at(grid).abs().max())


def _atan(x: np.ndarray) -> np.ndarray:
    """``arctan`` element by element through the C library (correctly rounded), not numpy's:
    numpy's AVX-512 arctan differs in the last bit from its other paths, and so the same
    seed would give other signals, and other training data, on another CPU."""
    return np.frompyfunc(math.atan, 1, 1)(x).astype(np.float64)


@dataclass(frozen=True)
class MultiSineConfig:
    """Distribution of the paper's multi-sine excitation (section IV.A).

    ``u(t) = sum_{i=1}^{L} M_i sin(w_i t + Phi_i)`` with ``M_i ~ N(amplitude_mean,
    amplitude_std^2)``, ``w_i ~ U(freq_low, freq_high)`` (rad/s), ``Phi_i ~ U(-pi, pi)``,
    re-drawn every ``resample_period`` seconds and passed through a first-order low-pass filter
    with time constant ``filter_tau`` seconds (``0`` means no filter).

    Attributes:
        n_sines: L, the number of sines per segment.
        amplitude_mean, amplitude_std: mean and standard deviation of the amplitudes M_i.
        freq_low, freq_high: bounds of the angular frequencies w_i, rad/s.
        resample_period: segment length, seconds.
        filter_tau: low-pass time constant, seconds; 0 disables the filter.
    """

    n_sines: int = 3
    amplitude_mean: float = 1.0
    amplitude_std: float = 1.0
    freq_low: float = 0.5
    freq_high: float = 1.5
    resample_period: float = 0.25
    filter_tau: float = 0.05

    def __post_init__(self) -> None:
        if isinstance(self.n_sines, bool) or not isinstance(self.n_sines, int | np.integer):
            raise ArgumentError(f"n_sines must be an integer, got {self.n_sines!r}")
        if self.n_sines < 1:
            raise ArgumentError(f"n_sines must be >= 1, got {self.n_sines}")
        for name in ("amplitude_mean", "amplitude_std", "freq_low", "freq_high"):
            if not math.isfinite(getattr(self, name)):
                raise ArgumentError(f"{name} must be finite, got {getattr(self, name)}")
        if self.amplitude_std < 0:
            raise ArgumentError(f"amplitude_std must be >= 0, got {self.amplitude_std}")
        if not self.freq_low < self.freq_high:
            raise ArgumentError(
                f"freq_low must be below freq_high, got {self.freq_low} >= {self.freq_high}"
            )
        if not (math.isfinite(self.resample_period) and self.resample_period > 0):
            raise ArgumentError(f"resample_period must be positive, got {self.resample_period}")
        if not (math.isfinite(self.filter_tau) and self.filter_tau >= 0):
            raise ArgumentError(f"filter_tau must be >= 0 (0: no filter), got {self.filter_tau}")


class MultiSine(InputSignal):
    """A batch of independent filtered multi-sine signals over ``[0, duration]`` seconds.

    Within segment k, ``t in [t_k, t_{k+1})`` with ``t_k = k * resample_period``, the filtered
    signal is evaluated in closed form: the first-order filter ``tau y' = s - y`` driven by
    ``s(t) = sum_i M_i sin(w_i t + Phi_i)`` (absolute time ``t``) has the solution

        ``y(t) = sum_i A_i sin(w_i t + psi_i) + c_k exp(-(t - t_k) / tau)``,
        ``A_i = M_i / sqrt(1 + (w_i tau)^2)``,  ``psi_i = Phi_i - atan(w_i tau)``,

    the steady-state response plus a transient whose coefficient ``c_k`` makes ``y``
    continuous at ``t_k``; segment 0 starts in steady state (``c_0 = 0``). Times before 0 or
    after the last segment use the first or last segment's formula.

    Build with :meth:`sample` (random) or :meth:`from_metadata` (re-creation).
    """

    kind = "multisine"

    def __init__(
        self,
        amplitudes: np.ndarray,
        frequencies: np.ndarray,
        phases: np.ndarray,
        duration: float,
        config: MultiSineConfig = MultiSineConfig(),  # noqa: B008 (frozen, immutable)
        seed: int | None = None,
    ) -> None:
        """Build from drawn parameters, each ``(count, segments, n_sines)``: ``M`` (input
        units), ``w`` (rad/s), ``Phi`` (rad). ``seed`` is only recorded for metadata."""
        amplitudes = np.asarray(amplitudes, dtype=np.float64)
        frequencies = np.asarray(frequencies, dtype=np.float64)
        phases = np.asarray(phases, dtype=np.float64)
        if not (amplitudes.shape == frequencies.shape == phases.shape) or amplitudes.ndim != 3:
            raise ArgumentError(
                "amplitudes, frequencies and phases must share a shape (count, segments, "
                f"n_sines), got {amplitudes.shape}, {frequencies.shape}, {phases.shape}"
            )
        segments = _segment_count(duration, config.resample_period)
        if amplitudes.shape[1] != segments or amplitudes.shape[2] != config.n_sines:
            raise ArgumentError(
                f"parameters have shape {amplitudes.shape} but duration {duration} s and the "
                f"config need (count, {segments}, {config.n_sines})"
            )
        self.count = amplitudes.shape[0]
        self.duration = float(duration)
        self.config = config
        self.seed = seed
        #: Raw drawn parameters, (count, segments, n_sines), as numpy float64 arrays.
        self.amplitudes, self.frequencies, self.phases = amplitudes, frequencies, phases

        tau, period = config.filter_tau, config.resample_period
        wt = frequencies * tau
        gain = amplitudes / np.sqrt(1.0 + wt**2)
        shift = phases - _atan(wt)
        starts = np.arange(segments) * period
        # Transient coefficients: c_k = y_{k-1}(t_k) - steady_k(t_k), computed in segment order
        # (y_{k-1} at its end contains c_{k-1}).
        coef = np.zeros((self.count, segments))
        if tau > 0:
            decay = math.exp(-period / tau)
            for k in range(1, segments):
                t = starts[k]
                prev = (gain[:, k - 1] * np.sin(frequencies[:, k - 1] * t + shift[:, k - 1])).sum(
                    -1
                ) + coef[:, k - 1] * decay
                steady = (gain[:, k] * np.sin(frequencies[:, k] * t + shift[:, k])).sum(-1)
                coef[:, k] = prev - steady
        self._starts = starts
        # Segment-major, so that the coefficients of segment k are one contiguous view.
        self._gain = torch.from_numpy(np.ascontiguousarray(gain.transpose(1, 0, 2)))
        self._freq = torch.from_numpy(np.ascontiguousarray(frequencies.transpose(1, 0, 2)))
        self._shift = torch.from_numpy(np.ascontiguousarray(shift.transpose(1, 0, 2)))
        self._coef = torch.from_numpy(np.ascontiguousarray(coef.T))
        self._has_transient = tau > 0 and segments > 1
        # Per-segment views, so that a scalar-time call does no tensor indexing.
        self._parts = list(
            zip(
                self._gain.unbind(0),
                self._freq.unbind(0),
                self._shift.unbind(0),
                self._coef.unbind(0),
                strict=True,
            )
        )

    @classmethod
    def sample(
        cls,
        count: int,
        duration: float,
        config: MultiSineConfig = MultiSineConfig(),  # noqa: B008 (frozen, immutable)
        seed: int = 0,
    ) -> MultiSine:
        """Draw ``count`` signals over ``[0, duration]`` seconds.

        ``segments = floor(duration / resample_period) + 1`` parameter sets are drawn per
        signal with ``numpy.random.default_rng(seed)`` in this fixed order: all amplitudes
        ``normal(amplitude_mean, amplitude_std, (count, segments, n_sines))``, then all
        frequencies ``uniform(freq_low, freq_high, same shape)``, then all phases
        ``uniform(-pi, pi, same shape)``. The draws do not depend on ``filter_tau``.
        """
        if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
            raise ArgumentError(f"count must be a positive integer, got {count!r}")
        segments = _segment_count(duration, config.resample_period)
        shape = (int(count), segments, config.n_sines)
        rng = np.random.default_rng(seed)
        amplitudes = rng.normal(config.amplitude_mean, config.amplitude_std, shape)
        frequencies = rng.uniform(config.freq_low, config.freq_high, shape)
        phases = rng.uniform(-math.pi, math.pi, shape)
        return cls(amplitudes, frequencies, phases, duration, config, seed=int(seed))

    @property
    def segments(self) -> int:
        """Number of parameter segments."""
        return len(self._starts)

    @property
    def breakpoints(self) -> np.ndarray:
        """The re-sampling instants ``t_k``, k >= 1: ``u`` is continuous there (filtered) but
        its slope jumps; ``u`` itself jumps when ``filter_tau == 0``."""
        return self._starts[1:].copy()

    def _segment(self, t: float) -> int:
        k = int(t // self.config.resample_period)
        return min(max(k, 0), len(self._starts) - 1)

    def __call__(self, t: float | Tensor) -> Tensor:
        t = _as_time(t)
        k = self._segment(t)  # one segment for the whole batch
        gain, freq, shift, coef = self._parts[k]
        out = (gain * torch.add(shift, freq, alpha=t).sin_()).sum(-1)
        if self._has_transient and k > 0:
            out.add_(coef, alpha=math.exp(-(t - self._starts[k]) / self.config.filter_tau))
        return out

    def sample_at(self, times: Sequence[float] | np.ndarray | Tensor) -> Tensor:
        arr = _as_times(times)
        out = torch.empty(self.count, len(arr), dtype=torch.float64)
        chunk = max(1, _CHUNK_ELEMENTS // (self.count * self.config.n_sines))
        for lo in range(0, len(arr), chunk):
            tt = arr[lo : lo + chunk]
            seg = np.clip(
                np.floor_divide(tt, self.config.resample_period).astype(np.int64),
                0,
                len(self._starts) - 1,
            )
            idx = torch.from_numpy(seg)
            t = torch.from_numpy(tt).reshape(-1, 1, 1)  # (K, 1, 1)
            val = (self._gain[idx] * torch.sin(self._freq[idx] * t + self._shift[idx])).sum(-1)
            if self._has_transient:
                local = torch.from_numpy(tt - self._starts[seg]).reshape(-1, 1)
                val += self._coef[idx] * torch.exp(-local / self.config.filter_tau)
            out[:, lo : lo + chunk] = val.T
        return out

    def to_metadata(self) -> dict[str, Any]:
        """``kind``, ``seed``, ``count``, ``duration`` and the config fields; re-creates the
        signal exactly through :meth:`from_metadata` (only for signals made by
        :meth:`sample`)."""
        if self.seed is None:
            raise ArgumentError("this MultiSine was built from explicit parameters, not a seed")
        return {
            "kind": self.kind,
            "seed": self.seed,
            "count": self.count,
            "duration": self.duration,
            "config": asdict(self.config),
        }

    @classmethod
    def from_metadata(cls, meta: dict[str, Any]) -> MultiSine:
        """Rebuild the signal described by :meth:`to_metadata`."""
        _check_kind(meta, cls.kind)
        known = {f.name for f in fields(MultiSineConfig)}
        raw = dict(meta.get("config", {}))
        unknown = set(raw) - known
        if unknown:
            raise ArgumentError(f"unknown multi-sine config fields: {', '.join(sorted(unknown))}")
        return cls.sample(
            int(meta["count"]), float(meta["duration"]), MultiSineConfig(**raw), int(meta["seed"])
        )

    def __repr__(self) -> str:
        return (
            f"MultiSine(count={self.count}, duration={self.duration}, seed={self.seed}, "
            f"config={self.config})"
        )


class ConstantInput(InputSignal):
    """Inputs held constant in time: ``value`` is a scalar or one value per signal (count,).

    ``ConstantInput(count)`` is the zero input used for zero-input data (Remark 3).
    """

    kind = "constant"

    def __init__(self, count: int, value: float | Sequence[float] | np.ndarray = 0.0) -> None:
        if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
            raise ArgumentError(f"count must be a positive integer, got {count!r}")
        vals = np.broadcast_to(np.asarray(value, dtype=np.float64), (int(count),))
        self.count = int(count)
        self._value = torch.tensor(vals, dtype=torch.float64)

    def __call__(self, t: float | Tensor) -> Tensor:
        return self._value.clone()

    def sample_at(self, times: Sequence[float] | np.ndarray | Tensor) -> Tensor:
        arr = _as_times(times)
        return self._value.reshape(-1, 1).expand(self.count, len(arr)).clone()

    def to_metadata(self) -> dict[str, Any]:
        return {"kind": self.kind, "count": self.count, "value": self._value.tolist()}

    @classmethod
    def from_metadata(cls, meta: dict[str, Any]) -> ConstantInput:
        _check_kind(meta, cls.kind)
        return cls(int(meta["count"]), meta["value"])

    def __repr__(self) -> str:
        return f"ConstantInput(count={self.count})"


class SampledInput(InputSignal):
    """Logged inputs ``values`` (count, K) at increasing ``times`` (K,) seconds, linearly
    interpolated between samples and held at the end values outside ``[times[0], times[-1]]``.
    """

    kind = "sampled"

    def __init__(
        self, times: Sequence[float] | np.ndarray | Tensor, values: np.ndarray | Tensor
    ) -> None:
        arr = _as_times(times)
        vals = torch.as_tensor(values, dtype=torch.float64)
        if vals.ndim == 1:
            vals = vals.reshape(1, -1)
        if vals.ndim != 2 or vals.shape[1] != len(arr):
            raise ArgumentError(
                f"values must have shape (count, {len(arr)}) to match times, "
                f"got {tuple(vals.shape)}"
            )
        if len(arr) < 1:
            raise ArgumentError("times must hold at least one sample")
        if not (np.isfinite(arr).all() and bool(torch.isfinite(vals).all())):
            raise ArgumentError("times and values must be finite")
        if len(arr) > 1 and not (np.diff(arr) > 0).all():
            raise ArgumentError("times must be strictly increasing")
        self.count = vals.shape[0]
        self.times = arr
        self._times_list = arr.tolist()
        self._columns = vals.T.contiguous()  # (K, count): one sample is a contiguous row

    @property
    def breakpoints(self) -> np.ndarray:
        """The sample times: the interpolant's slope changes at each."""
        return self.times.copy()

    @property
    def values(self) -> Tensor:
        """The logged samples, (count, K)."""
        return self._columns.T

    def __call__(self, t: float | Tensor) -> Tensor:
        t = _as_time(t)
        ts = self._times_list
        if t <= ts[0]:
            return self._columns[0].clone()
        if t >= ts[-1]:
            return self._columns[-1].clone()
        j = bisect.bisect_right(ts, t) - 1
        w = (t - ts[j]) / (ts[j + 1] - ts[j])
        return torch.lerp(self._columns[j], self._columns[j + 1], w)

    def sample_at(self, times: Sequence[float] | np.ndarray | Tensor) -> Tensor:
        arr = _as_times(times)
        if len(self.times) == 1:
            return self._columns[0].reshape(-1, 1).expand(self.count, len(arr)).clone()
        tc = np.clip(arr, self.times[0], self.times[-1])
        j = np.clip(np.searchsorted(self.times, tc, side="right") - 1, 0, len(self.times) - 2)
        w = torch.from_numpy((tc - self.times[j]) / (self.times[j + 1] - self.times[j]))
        jt = torch.from_numpy(j)
        return torch.lerp(self._columns[jt], self._columns[jt + 1], w.reshape(-1, 1)).T

    def to_metadata(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "times": self.times.tolist(),
            "values": self.values.tolist(),
        }

    @classmethod
    def from_metadata(cls, meta: dict[str, Any]) -> SampledInput:
        _check_kind(meta, cls.kind)
        return cls(np.asarray(meta["times"]), np.asarray(meta["values"]))

    def __repr__(self) -> str:
        return f"SampledInput(count={self.count}, samples={len(self.times)})"


_KINDS: dict[str, type[InputSignal]] = {
    cls.kind: cls for cls in (MultiSine, ConstantInput, SampledInput)
}


def signal_from_metadata(meta: dict[str, Any]) -> InputSignal:
    """Rebuild any signal from its ``to_metadata()`` dict, dispatching on ``kind``."""
    kind = meta.get("kind")
    if kind not in _KINDS:
        raise ArgumentError(
            f"unknown signal kind {kind!r}; known kinds: {', '.join(sorted(_KINDS))}"
        )
    return _KINDS[kind].from_metadata(meta)  # type: ignore[attr-defined]


def _check_kind(meta: dict[str, Any], kind: str) -> None:
    if meta.get("kind") != kind:
        raise ArgumentError(f"metadata describes a {meta.get('kind')!r} signal, not {kind!r}")


def _segment_count(duration: float, period: float) -> int:
    """Segments covering ``[0, duration]``: ``floor(duration / period) + 1``."""
    if not (math.isfinite(duration) and duration >= 0):
        raise ArgumentError(f"duration must be a finite number of seconds >= 0, got {duration}")
    return int(duration // period) + 1
