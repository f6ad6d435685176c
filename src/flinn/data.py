"""Datasets of sampled input/state trajectories: validation, subsets, and .npz/.csv I/O.

A :class:`Dataset` holds N trajectories sampled at one period ``dt`` (seconds): per trajectory,
states ``x`` of shape (K_i+1, n) and inputs ``u`` of shape (K_i+1,) for one input, or
(K_i+1, m) for ``m >= 2`` inputs, sample k at time ``k * dt``. All arrays are float64 and
read-only. Trajectories may have different lengths (real logs are ragged); when they all have
the same length the dataset is *dense* and ``x`` (N, K+1, n), ``u`` (N, K+1) (or
(N, K+1, m)) are available as single arrays.

Example:
    >>> import numpy as np
    >>> ds = Dataset(np.zeros((3, 11, 2)), np.zeros((3, 11)), dt=0.01, system="c1")
    >>> ds
    Dataset(3 trajectories x 11 samples, dt=0.01 s (100 Hz), system='c1', states=('x1', 'x2'))
    >>> train, validation = ds.split(0.3, seed=0)
    >>> len(train), len(validation)
    (2, 1)
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .dataset_files import (
    CSV_DT_RTOL,
    FLOAT32_MAX,
    FileContents,
    dataset_suffix,
    read_csv,
    read_npz,
    write_csv,
    write_npz,
)
from .errors import DataError

__all__ = ["Dataset", "Trajectory"]

PathLike = str | os.PathLike


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One trajectory: states ``x`` (K+1, n), inputs ``u`` (K+1,) (one input) or (K+1, m)
    (``m >= 2`` inputs), sample k at ``k * dt`` s."""

    x: np.ndarray
    u: np.ndarray
    dt: float

    @property
    def times(self) -> np.ndarray:
        """Sample times ``k * dt``, seconds, shape (K+1,)."""
        return np.arange(len(self.u)) * self.dt


class Dataset:
    """N trajectories of states and inputs at one sampling period, validated and immutable.

    Args:
        x: states, a dense array (N, K+1, n) or a list of N arrays (K_i+1, n).
        u: inputs, a dense array (N, K+1) or a list of N arrays (K_i+1,); for ``m >= 2``
            inputs (N, K+1, m) or arrays (K_i+1, m). A trailing axis of size 1 is refused:
            one input is stored without it, as it always was. Every value of
            ``x`` and ``u`` must be finite and within float32's range (|value| <= 3.4e38),
            since learning runs in float32.
        dt: sampling period, seconds (positive, finite).
        system: optional system name, e.g. ``"c1"``.
        state_names: one name per state; default ``("x1", ..., "xn")``.
        metadata: a JSON-serializable dict (how the data was made). It is stored as its JSON
            round trip, so tuples become lists, exactly as after a save and load.

    Raises:
        DataError: naming the field and the problem, for any malformed input.
    """

    def __init__(
        self,
        x: Any,
        u: Any,
        dt: float,
        system: str | None = None,
        state_names: Sequence[str] | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        x_flat, x_lengths = _flatten(x, "x", sample_ndim=2)
        u_flat, u_lengths = _flatten_inputs(u)
        if len(x_lengths) != len(u_lengths):
            raise DataError(f"x has {len(x_lengths)} trajectories but u has {len(u_lengths)}")
        for i, (kx, ku) in enumerate(zip(x_lengths, u_lengths, strict=True)):
            if kx != ku:
                raise DataError(f"trajectory {i}: x has {kx} samples but u has {ku}")
            if kx < 2:
                raise DataError(f"trajectory {i} has {kx} sample(s); at least 2 are needed")
        n = x_flat.shape[1]
        if n == 0:
            raise DataError("x has 0 states per sample; expected shape (N, K+1, n) with n >= 1")
        self._offsets = np.concatenate([[0], np.cumsum(x_lengths)]).astype(np.int64)
        self._state_names = _check_state_names(state_names, n)
        self._check_values(x_flat, "x", self._state_names)
        self._check_values(u_flat, "u", _input_names(u_flat))
        self._x, self._u = x_flat, u_flat
        self._x.flags.writeable = False
        self._u.flags.writeable = False
        self._dt = _check_dt(dt)
        longest = int(self.lengths.max())
        if not math.isfinite((longest - 1) * self._dt):
            raise DataError(
                f"dt={self._dt:g} s times {longest - 1} steps overflows: sample times "
                "must be finite"
            )
        if system is not None and not isinstance(system, str):
            raise DataError(f"system must be a string name or None, got {type(system).__name__}")
        self._system = system
        self._metadata_json = _metadata_to_json(metadata)

    # ----- shape and properties -------------------------------------------------------------

    @property
    def n(self) -> int:
        """State dimension."""
        return self._x.shape[1]

    @property
    def m(self) -> int:
        """Input dimension: 1 when ``u`` is stored as (K+1,) per trajectory, else its width."""
        return 1 if self._u.ndim == 1 else self._u.shape[1]

    @property
    def num_trajectories(self) -> int:
        return len(self._offsets) - 1

    def __len__(self) -> int:
        return self.num_trajectories

    @property
    def lengths(self) -> np.ndarray:
        """Samples per trajectory (K_i+1), int64, shape (N,)."""
        return np.diff(self._offsets)

    @property
    def num_samples(self) -> int:
        """Total samples over all trajectories."""
        return self._x.shape[0]

    @property
    def is_dense(self) -> bool:
        """True when every trajectory has the same number of samples."""
        lengths = self.lengths
        return bool(np.all(lengths == lengths[0]))

    @property
    def dt(self) -> float:
        """Sampling period, seconds."""
        return self._dt

    @property
    def rate(self) -> float:
        """Sampling rate, Hz."""
        return 1.0 / self._dt

    @property
    def system(self) -> str | None:
        return self._system

    @property
    def state_names(self) -> tuple[str, ...]:
        return self._state_names

    @property
    def metadata(self) -> dict[str, Any]:
        """A fresh copy of the metadata dict (changing it does not change the dataset)."""
        return json.loads(self._metadata_json)

    @property
    def x(self) -> np.ndarray:
        """States, float64, shape (N, K+1, n); dense datasets only."""
        return self._x.reshape(self.num_trajectories, self._dense_length("x"), self.n)

    @property
    def u(self) -> np.ndarray:
        """Inputs, float64, shape (N, K+1) for one input, (N, K+1, m) for ``m >= 2``;
        dense datasets only."""
        return self._u.reshape(self.num_trajectories, self._dense_length("u"), *self._u.shape[1:])

    @property
    def times(self) -> np.ndarray:
        """Sample times ``k * dt``, seconds, shape (K+1,); dense datasets only."""
        return np.arange(self._dense_length("times")) * self._dt

    def trajectory(self, i: int) -> Trajectory:
        """Trajectory ``i`` (negative indices count from the end), as read-only views."""
        index = _check_index(i, self.num_trajectories)
        start, stop = self._offsets[index], self._offsets[index + 1]
        return Trajectory(x=self._x[start:stop], u=self._u[start:stop], dt=self._dt)

    def trajectories(self) -> list[Trajectory]:
        """Every trajectory, in order (works for ragged datasets too)."""
        return [self.trajectory(i) for i in range(self.num_trajectories)]

    def __iter__(self) -> Iterator[Trajectory]:
        return iter(self.trajectories())

    # ----- derived datasets -----------------------------------------------------------------

    def subset(self, indices: Iterable[int]) -> Dataset:
        """The trajectories at ``indices`` (in that order, repeats allowed), same metadata."""
        chosen = [_check_index(i, self.num_trajectories) for i in indices]
        if not chosen:
            raise DataError("subset: indices is empty; a dataset needs at least one trajectory")
        return self._like([self.trajectory(i) for i in chosen])

    def split(
        self, validation_fraction: float, seed: int | np.random.Generator
    ) -> tuple[Dataset, Dataset]:
        """Split by trajectory into (train, validation), at random but reproducibly.

        ``round(validation_fraction * N)`` trajectories, clamped to [1, N-1], go to
        validation; both parts keep the original order. ``seed`` is an int or a numpy
        ``Generator`` (which is advanced).
        """
        fraction = float(validation_fraction)
        if not 0.0 < fraction < 1.0:
            raise DataError(f"validation_fraction must be in (0, 1), got {validation_fraction}")
        count = self.num_trajectories
        if count < 2:
            raise DataError(
                f"cannot split a dataset of {count} trajectory: train and validation "
                "each need at least one"
            )
        n_val = min(max(round(fraction * count), 1), count - 1)
        order = np.random.default_rng(seed).permutation(count)
        validation, train = np.sort(order[:n_val]), np.sort(order[n_val:])
        return self.subset(train.tolist()), self.subset(validation.tolist())

    def concatenate(self, other: Dataset) -> Dataset:
        """This dataset's trajectories followed by ``other``'s (same dt, n, m and state names).

        The system name is kept where the two agree (or one is None); differing metadata is
        kept as ``{"parts": [self.metadata, other.metadata]}``.
        """
        mismatches = []
        if not abs(self.dt - other.dt) <= 1e-9 * self.dt:
            mismatches.append(f"sampling periods {self.dt:g} s and {other.dt:g} s")
        if self.state_names != other.state_names:
            mismatches.append(f"states {self.state_names} and {other.state_names}")
        if self.m != other.m:
            mismatches.append(f"{self.m} and {other.m} inputs")
        if None not in (self.system, other.system) and self.system != other.system:
            mismatches.append(f"systems {self.system!r} and {other.system!r}")
        if mismatches:
            raise DataError(f"cannot concatenate datasets with {'; '.join(mismatches)}")
        metadata = self.metadata
        if metadata != other.metadata:
            metadata = {"parts": [metadata, other.metadata]}
        trajs = self.trajectories() + other.trajectories()
        system = self.system if self.system is not None else other.system
        return self._like(trajs, system=system, metadata=metadata)

    def with_metadata(self, entries: Mapping[str, Any]) -> Dataset:
        """A copy whose metadata is this one's updated with ``entries``."""
        return self._like(self.trajectories(), metadata={**self.metadata, **entries})

    def with_state_order(self, names: Sequence[str]) -> Dataset:
        """A copy whose state columns are in the order of ``names``, which must be this
        dataset's state names in some order (DataError otherwise)."""
        names = tuple(str(s) for s in names)
        if sorted(names) != sorted(self.state_names):
            raise DataError(f"dataset states {self.state_names} are not {names} in another order")
        order = [self.state_names.index(s) for s in names]
        trajs = [Trajectory(t.x[:, order], t.u, t.dt) for t in self]
        return self._like(trajs, state_names=names)

    def check_compatible(
        self,
        n: int | None = None,
        dt: float | None = None,
        state_names: Sequence[str] | None = None,
        rtol: float = 1e-9,
        m: int | None = None,
    ) -> None:
        """Raise DataError unless the dataset matches a model's n, dt, state names and
        number of inputs ``m``."""
        if n is not None and n != self.n:
            raise DataError(f"dataset has {self.n} states but the model expects {n}")
        if m is not None and m != self.m:
            raise DataError(f"dataset has {self.m} input(s) but the model expects {m}")
        if dt is not None and not abs(self.dt - dt) <= rtol * abs(dt):
            raise DataError(
                f"dataset sampling period {self.dt:g} s does not match the model's {dt:g} s"
            )
        if state_names is not None and tuple(state_names) != self.state_names:
            raise DataError(
                f"dataset state names {self.state_names} do not match the model's "
                f"{tuple(state_names)}"
            )

    # ----- description ----------------------------------------------------------------------

    def __repr__(self) -> str:
        lengths = self.lengths
        if self.is_dense:
            size = f"{self.num_trajectories} trajectories x {lengths[0]} samples"
        else:
            size = (
                f"{self.num_trajectories} trajectories, {lengths.min()}-{lengths.max()} samples"
                f" ({self.num_samples} in all)"
            )
        inputs = "" if self.m == 1 else f", inputs={self.m}"
        return (
            f"Dataset({size}, dt={self.dt:g} s ({self.rate:g} Hz), system={self.system!r}, "
            f"states={self.state_names}{inputs})"
        )

    def summary(self) -> str:
        """A few lines describing the dataset, for logs and the CLI."""
        lengths = self.lengths
        durations = (lengths - 1) * self.dt
        lines = [
            f"system:       {self.system or '-'}",
            f"trajectories: {self.num_trajectories}" + ("" if self.is_dense else " (ragged)"),
            f"samples:      {self.num_samples} ({lengths.min()}-{lengths.max()} per trajectory)",
            f"duration:     {durations.min():g}-{durations.max():g} s per trajectory",
            f"dt:           {self.dt:g} s ({self.rate:g} Hz)",
            f"states:       {', '.join(self.state_names)}",
            *([f"inputs:       {', '.join(_input_names(self._u))}"] if self.m > 1 else []),
            f"metadata:     {', '.join(self.metadata) or '-'}",
        ]
        return "\n".join(lines)

    # ----- files ----------------------------------------------------------------------------

    def save(self, path: PathLike) -> None:
        """Write to ``path``, a ``.npz`` (everything) or ``.csv`` (arrays only), atomically."""
        if dataset_suffix(path) == ".csv":
            self.to_csv(path)
            return
        dense = self.is_dense
        write_npz(
            path,
            self.x if dense else self._x,
            self.u if dense else self._u,
            self.dt,
            lengths=None if dense else self.lengths,
            system=self.system,
            state_names=self.state_names,
            metadata=self.metadata,
        )

    @classmethod
    def load(cls, path: PathLike) -> Dataset:
        """Read a dataset written by :meth:`save` (or a plain .npz with x, u, dt, or a CSV)."""
        if dataset_suffix(path) == ".csv":
            return cls.from_csv(path)
        return cls._from_contents(path, read_npz(path))

    def to_csv(self, path: PathLike) -> None:
        """Write columns ``trajectory,t,<state names>,u`` (``u1..um`` for ``m >= 2`` inputs),
        one row per sample, exact floats."""
        write_csv(path, self.state_names, ((t.times, t.x, t.u) for t in self), m=self.m)

    @classmethod
    def from_csv(
        cls,
        path: PathLike,
        dt: float | None = None,
        system: str | None = None,
        m: int | None = None,
    ) -> Dataset:
        """Read columns ``trajectory,t,<states>,u`` (header required) into a dataset.

        The input columns are ``u`` (one input) or ``u1, ..., um`` (``m >= 2``, in that
        order, last); the state columns are those between ``t`` and them. Rows of one
        trajectory must be contiguous with evenly increasing ``t`` (relative tolerance 1e-6,
        the same step in every trajectory). ``dt`` defaults to that step; if given, it must
        match it. ``m``, if given, is the number of inputs the file must have. Each
        trajectory's times restart at 0 in the dataset.
        """
        contents = read_csv(path)
        where, step = Path(path), contents.dt
        held = 1 if contents.u[0].ndim == 1 else contents.u[0].shape[1]
        if m is not None and m != held:
            columns = "column" if held == 1 else "columns"
            raise DataError(f"{where}: {held} input {columns} but the system has {m}")
        if dt is not None and not abs(_check_dt(dt) - step) <= CSV_DT_RTOL * step:
            raise DataError(f"{where}: dt={dt:g} s was given but the t column steps by {step:g} s")
        given = {"dt": dt} if dt is not None else {}
        return cls._from_contents(where, replace(contents, system=system, **given))

    # ----- internals ------------------------------------------------------------------------

    def _like(self, trajs: list[Trajectory], **changes: Any) -> Dataset:
        """A dataset of ``trajs`` with this one's dt, system, names and metadata, or ``changes``."""
        fields = {
            "dt": self.dt,
            "system": self.system,
            "state_names": self.state_names,
            "metadata": self.metadata,
            **changes,
        }
        return Dataset([t.x for t in trajs], [t.u for t in trajs], **fields)

    def _dense_length(self, what: str) -> int:
        if not self.is_dense:
            lengths = self.lengths
            raise DataError(
                f"dataset.{what} needs trajectories of one length, but these have "
                f"{lengths.min()}-{lengths.max()} samples; use dataset.trajectories()"
            )
        return int(self.lengths[0])

    def _check_values(self, flat: np.ndarray, field: str, names: Sequence[str]) -> None:
        """DataError at the first sample that is not finite or is beyond float32's range."""
        # Learning runs in float32 by default: a finite 1e300 would become inf there and
        # surface epochs later as a NaN loss, far from its cause.
        bad_values = ~(np.abs(flat) <= FLOAT32_MAX)  # also True for NaN
        bad = np.flatnonzero(bad_values.reshape(len(flat), -1).any(axis=1))
        if bad.size == 0:
            return
        row = int(bad[0])
        traj = int(np.searchsorted(self._offsets, row, side="right") - 1)
        where = f"trajectory {traj}, sample {row - self._offsets[traj]}"
        if flat.ndim == 2:
            j = int(np.flatnonzero(bad_values[row])[0])
            kind = "state" if field == "x" else "input"
            value, where = flat[row, j], f"{where}, {kind} {names[j]!r}"
        else:
            value = flat[row]
        if np.isfinite(value):
            raise DataError(
                f"{field} has a value beyond float32's range ({value:g}, |value| must be <= "
                f"{FLOAT32_MAX:g}) at {where}"
            )
        raise DataError(f"{field} has a non-finite value ({value}) at {where}")

    @classmethod
    def _from_contents(cls, path: PathLike, contents: FileContents) -> Dataset:
        """A dataset of a file's contents; a DataError names ``path``."""
        try:
            return cls(
                contents.x,
                contents.u,
                dt=contents.dt,
                system=contents.system,
                state_names=contents.state_names,
                metadata=contents.metadata,
            )
        except DataError as error:
            raise DataError(f"{path}: {error}") from None


# ----- validation helpers -------------------------------------------------------------------


def _as_float_array(a: Any, field: str) -> np.ndarray:
    """``a`` as a new float64 array; accepts numpy arrays, nested lists and CPU/GPU tensors."""
    if hasattr(a, "detach"):  # a torch tensor, without importing torch
        a = a.detach().cpu().numpy()
    try:
        arr = np.asarray(a)
    except (TypeError, ValueError) as error:
        raise DataError(f"{field} is not a numeric array: {error}") from None
    if arr.dtype.kind not in "iuf":
        raise DataError(f"{field} must hold real numbers, got dtype {arr.dtype}")
    return np.array(arr, dtype=np.float64)


def _flatten(
    a: Any, field: str, sample_ndim: int, per_input: bool = False
) -> tuple[np.ndarray, list[int]]:
    """Dense (N, K+1[, n]) or list of (K_i+1[, n]) -> samples stacked along axis 0, lengths.

    ``per_input``: the trailing axis counts inputs (``m``), not states (``n``)."""
    width, what = ("m", "inputs") if per_input else ("n", "states")
    per_sample = f"(K+1, {width})" if sample_ndim == 2 else "(K+1,)"
    if isinstance(a, (list, tuple)):
        if not a:
            raise DataError(f"dataset is empty: {field} has no trajectories")
        parts = [_as_float_array(item, f"{field}[{i}]") for i, item in enumerate(a)]
        for i, part in enumerate(parts):
            if part.ndim != sample_ndim:
                raise DataError(
                    f"{field}[{i}] must have shape {per_sample}, got shape {part.shape}"
                )
            if part.shape[1:] != parts[0].shape[1:]:
                raise DataError(
                    f"{field}[{i}] has {part.shape[1]} {what} but {field}[0] has "
                    f"{parts[0].shape[1]}"
                )
        return np.concatenate(parts), [len(p) for p in parts]
    arr = _as_float_array(a, field)
    if arr.ndim != sample_ndim + 1:
        expected = f"(N, K+1, {width})" if sample_ndim == 2 else "(N, K+1)"
        hint = ""
        if arr.ndim == sample_ndim:
            hint = f"; for a single trajectory add a batch dimension ({field}[None])"
        raise DataError(f"{field} must have shape {expected}, got shape {arr.shape}{hint}")
    if arr.shape[0] == 0:
        raise DataError(f"dataset is empty: {field} has shape {arr.shape}")
    samples = arr.shape[0] * arr.shape[1]
    return arr.reshape(samples, *arr.shape[2:]), [arr.shape[1]] * arr.shape[0]


def _flatten_inputs(u: Any) -> tuple[np.ndarray, list[int]]:
    """:func:`_flatten` for inputs: (N, K+1) / (K_i+1,) for one input, (N, K+1, m) /
    (K_i+1, m) for ``m >= 2``; a trailing axis of size 1 is refused (one input has none)."""
    if isinstance(u, (list, tuple)):
        several = bool(u) and _ndim(u[0]) == 2
    else:
        several = _ndim(u) == 3
    if not several:
        return _flatten(u, "u", sample_ndim=1)
    flat, lengths = _flatten(u, "u", sample_ndim=2, per_input=True)
    if flat.shape[1] < 2:
        raise DataError(
            f"u has a trailing axis of {flat.shape[1]} input(s): store one input as (N, K+1) "
            "(or arrays (K+1,)), m >= 2 inputs as (N, K+1, m)"
        )
    return flat, lengths


def _ndim(a: Any) -> int | None:
    """``a``'s number of axes without copying it; None when it is no array (reported later)."""
    if hasattr(a, "ndim"):
        return int(a.ndim)
    try:
        return int(np.ndim(a))
    except (TypeError, ValueError):
        return None


def _input_names(u_flat: np.ndarray) -> tuple[str, ...]:
    """``("u",)`` for one input, ``("u1", ..., "um")`` for ``m >= 2``: the CSV columns."""
    if u_flat.ndim == 1:
        return ("u",)
    return tuple(f"u{j + 1}" for j in range(u_flat.shape[1]))


def _check_dt(dt: Any) -> float:
    try:
        if isinstance(dt, (str, bytes, bool)):
            raise TypeError
        value = float(dt)
    except (TypeError, ValueError):
        raise DataError(f"dt must be a number of seconds, got {dt!r}") from None
    if not (np.isfinite(value) and value > 0):
        raise DataError(f"dt must be a positive, finite sampling period in seconds, got {value}")
    return value


def _check_state_names(names: Sequence[str] | None, n: int) -> tuple[str, ...]:
    if names is None:
        return tuple(f"x{i + 1}" for i in range(n))
    if isinstance(names, str) or not isinstance(names, Sequence):
        # A file's header may hold any JSON value here: a number or an object is no list.
        kind = "the string" if isinstance(names, str) else type(names).__name__
        raise DataError(f"state_names must be a sequence of {n} strings, got {kind} {names!r}")
    names = tuple(names)
    if len(names) != n:
        raise DataError(f"state_names has {len(names)} entries but x has {n} states")
    for name in names:
        if not isinstance(name, str) or not name:
            raise DataError(f"state_names must be non-empty strings, got {name!r}")
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise DataError(f"state_names has duplicates: {', '.join(map(repr, duplicates))}")
    return names


def _metadata_to_json(metadata: Mapping[str, Any] | None) -> str:
    if metadata is None:
        return "{}"
    if not isinstance(metadata, Mapping):
        raise DataError(f"metadata must be a dict, got {type(metadata).__name__}")
    try:
        return json.dumps(dict(metadata), allow_nan=False)
    except (TypeError, ValueError) as error:
        raise DataError(f"metadata is not JSON-serializable: {error}") from None
    except RecursionError:
        raise DataError("metadata is nested too deeply to store as JSON") from None


def _check_index(i: Any, count: int) -> int:
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
        raise DataError(f"trajectory index must be an integer, got {i!r}")
    if not -count <= i < count:
        raise DataError(f"trajectory index {i} is out of range for {count} trajectories")
    return int(i) % count
