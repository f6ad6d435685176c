"""``N`` copies of a one-loop plant run side by side: the batched form from a single loop."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import PlantError
from .base import LoopPlant, box_arrays

__all__ = ["LoopBatch"]


class LoopBatch:
    """A :class:`~flinn.plants.base.Plant` of ``N`` independent copies of a
    :class:`~flinn.plants.base.LoopPlant`, one per row, made by calling ``make()``.

    The first copy is made at once (its ``dt``, ``state_box``, ``input_range`` and
    ``state_names`` are the batch's); :meth:`reset` makes more as a larger ``N`` asks for
    them. A row whose state is not finite has blown up: it is not stepped again and stays NaN.

    Args:
        make: returns a new, independent loop (a class or a factory without arguments).
        name: a label for messages.
    """

    def __init__(self, make: Callable[[], LoopPlant], name: str = "") -> None:
        self.make = make
        self.loops: list[Any] = [make()]
        first = self.loops[0]
        self.name = name or getattr(first, "name", "") or type(first).__name__
        self.dt = getattr(first, "dt", None)
        self.state_box = getattr(first, "state_box", None)
        self.input_range = getattr(first, "input_range", None)
        self.periodic = tuple(getattr(first, "periodic", ()))
        names = getattr(first, "state_names", None)
        if names is not None:
            self.state_names = tuple(names)
        try:
            self._n: int | None = box_arrays(self.state_box)[0].shape[0]
        except (TypeError, ValueError):
            self._n = None  # CheckedPlant names the bad box
        self._x = np.zeros((0, 0))

    def reset(self, x0: np.ndarray) -> np.ndarray:
        """Reset copy ``i`` to ``x0[i]`` (``x0`` ``(N, n)``); the states they are at."""
        while len(self.loops) < len(x0):
            self.loops.append(self.make())
        self._x = np.stack([self._one(loop.reset(row), "reset") for loop, row in self._rows(x0)])
        return self._x.copy()

    def step(self, u: np.ndarray) -> np.ndarray:
        """Step copy ``i`` with ``u[i]`` (``u`` ``(N, m)``); rows that blew up stay NaN."""
        out = np.full_like(self._x, np.nan)
        for i, (loop, row) in enumerate(self._rows(u)):
            if np.isfinite(self._x[i]).all() and np.isfinite(row).all():
                out[i] = self._one(loop.step(row), "step")
        self._x = out
        return out.copy()

    def _rows(self, a: np.ndarray) -> Any:
        return zip(self.loops, np.asarray(a, dtype=np.float64), strict=False)

    def _one(self, x: Any, call: str) -> np.ndarray:
        n = self._n
        out = np.asarray(x, dtype=np.float64).reshape(-1)
        if n is not None and out.shape != (n,):
            raise PlantError(
                f"plant {self.name!r}: one loop's {call} returned {out.shape[0]} numbers, "
                f"expected a state of {n}"
            )
        return out

    def __repr__(self) -> str:
        return f"LoopBatch({self.name!r}, {len(self.loops)} copies)"
