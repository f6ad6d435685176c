"""The plant interface: what ``flinn collect`` and ``flinn control`` run their loops on.

A plant is whatever turns a held input into the next sampled state: one of flinn's own
simulators, a gymnasium environment, a user's Python model, or (through files) hardware.

**Batched.** A :class:`Plant` runs ``N`` loops side by side, numpy float64:
``reset(x0 (N, n)) -> x (N, n)`` and ``step(u (N, m)) -> x (N, n)``, one call per sampling
period :attr:`~Plant.dt` with ``u`` held over it (zero-order hold). Batched, because the
identification round and the benchmark always run many loops from many starts, and the
built-in simulators integrate all of them in one tensor operation per RK4 substep. A
plant that is one loop by nature (a gymnasium environment, a user's scalar model) is a
:class:`LoopPlant`, ``reset(x0 (n,))`` and ``step(u (m,))``, and
:class:`~flinn.plants.batch.LoopBatch` makes ``N`` copies of it, one per row.

A row whose state becomes NaN or inf has blown up: the plant returns NaN for it from then on
(and the loop runner drops it); termination flags of gymnasium environments are ignored.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..errors import PlantError

__all__ = ["LoopPlant", "Plant", "box_arrays", "require_period"]


@runtime_checkable
class Plant(Protocol):
    """``N`` loops of a plant sampled every :attr:`dt` seconds (see the module docstring).

    Attributes:
        name: a short label for messages and files ("" when anonymous).
        dt: sampling (hold) period, seconds.
        state_names: one name per state, ``n`` of them.
        state_box: ``(low, high)``, float64 ``(n,)`` each: where loops may start and the
            scale of "settled" (1 % of its width); ``+-inf`` where the plant does not know.
        input_range: ``(low, high)``, float64 ``(m,)`` each: the inputs the plant accepts
            (it clips beyond them); ``+-inf`` where unbounded.

    Optional: ``periodic``, the indices of angle states read in ``(-pi, pi]`` (their logs are
    cut where they wrap, :func:`~flinn.plants.wraps.split_at_wraps`); default none.
    """

    name: str
    dt: float
    state_names: tuple[str, ...]
    state_box: tuple[np.ndarray, np.ndarray]
    input_range: tuple[np.ndarray, np.ndarray]

    def reset(self, x0: np.ndarray) -> np.ndarray:
        """Put the ``N`` loops at states ``x0`` ``(N, n)``; return the states they are at."""
        ...

    def step(self, u: np.ndarray) -> np.ndarray:
        """Hold ``u`` ``(N, m)`` for one period; return the next states ``(N, n)``."""
        ...


@runtime_checkable
class LoopPlant(Protocol):
    """One loop of a plant: as :class:`Plant` with ``x0`` ``(n,)``, ``u`` ``(m,)`` and
    states ``(n,)``. :class:`~flinn.plants.batch.LoopBatch` runs ``N`` copies of it."""

    dt: float
    state_box: tuple[np.ndarray, np.ndarray]
    input_range: tuple[np.ndarray, np.ndarray]

    def reset(self, x0: np.ndarray) -> np.ndarray:
        """Put the loop at state ``x0`` ``(n,)``; return the state it is at ``(n,)``."""
        ...

    def step(self, u: np.ndarray) -> np.ndarray:
        """Hold ``u`` ``(m,)`` for one period; return the next state ``(n,)``."""
        ...


def box_arrays(box: object, size: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` as float64 1-D arrays of one length (``size`` if given).

    Raises ValueError (the callers turn it into a one-line :class:`~flinn.errors.PlantError`)
    for anything else, or a low above its high."""
    low, high = (np.atleast_1d(np.asarray(side, dtype=np.float64)) for side in box)  # type: ignore[attr-defined]
    if low.ndim != 1 or low.shape != high.shape or (size is not None and low.shape != (size,)):
        want = f"{size} values each" if size is not None else "one length"
        raise ValueError(f"(low, high) with {want}, got shapes {low.shape} and {high.shape}")
    if np.isnan(low).any() or np.isnan(high).any() or (low > high).any():
        raise ValueError(f"low <= high without NaN, got {low.tolist()} and {high.tolist()}")
    return low, high


def require_period(plant: Any, dt: float | None) -> None:
    """Refuse (one line) a plant that does not step at the model's period ``dt`` (s)."""
    if dt is None:
        return
    own = float(plant.dt)
    if not math.isclose(own, float(dt), rel_tol=1e-9, abs_tol=1e-12):
        name = getattr(plant, "name", "") or type(plant).__name__
        raise PlantError(
            f"plant {name!r} steps every {own:g} s but the model samples every "
            f"{float(dt):g} s: train the model on logs sampled at the plant's period"
        )
