"""A plant checked at the door: its attributes once, every state it returns at each call.

:func:`~flinn.plants.spec.as_plant` wraps every plant in :class:`CheckedPlant`, so the loop
runners see one form (numpy float64, ``u`` always ``(N, m)``) and a user's plant that returns
the wrong shape is named in one line instead of failing deep inside a controller.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import PlantError
from .base import box_arrays

__all__ = ["CheckedPlant"]


class CheckedPlant:
    """``plant`` (a :class:`~flinn.plants.base.Plant`) with its attributes validated and
    its calls checked; ``n`` and ``m`` from its state box and input range.

    Raises:
        PlantError: a missing or malformed attribute (one line, naming it).
    """

    def __init__(self, plant: Any, label: str | None = None) -> None:
        self.plant = plant
        self.name = str(label or getattr(plant, "name", "") or type(plant).__name__)
        dt = getattr(plant, "dt", None)
        if isinstance(dt, bool) or not (
            isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0
        ):
            raise PlantError(f"plant {self.name!r}: dt must be a positive period in s, got {dt!r}")
        self.dt = float(dt)
        self.state_box = self._box("state_box")
        self.input_range = self._box("input_range")
        names = getattr(plant, "state_names", None)
        if names is None:
            names = tuple(f"x{i + 1}" for i in range(self.n))
        names = tuple(str(v) for v in names)
        if len(names) != self.n:
            raise PlantError(
                f"plant {self.name!r}: state_names has {len(names)} names but state_box "
                f"{self.n} states"
            )
        self.state_names = names
        periodic = tuple(getattr(plant, "periodic", ()) or ())
        if not all(isinstance(i, (int, np.integer)) and 0 <= i < self.n for i in periodic):
            raise PlantError(
                f"plant {self.name!r}: periodic must be state indices in 0..{self.n - 1}, "
                f"got {periodic}"
            )
        self.periodic = tuple(int(i) for i in periodic)
        self.system = getattr(plant, "system", None)  # the known model, if any
        self._count = 0

    def _box(self, field: str) -> tuple[np.ndarray, np.ndarray]:
        value = getattr(self.plant, field, None)
        if value is None:
            raise PlantError(f"plant {self.name!r} has no {field} (a (low, high) pair of arrays)")
        try:
            return box_arrays(value)
        except (TypeError, ValueError) as exc:
            raise PlantError(f"plant {self.name!r}: {field} must be {exc}") from None

    @property
    def n(self) -> int:
        """State dimension."""
        return int(self.state_box[0].shape[0])

    @property
    def m(self) -> int:
        """Number of inputs."""
        return int(self.input_range[0].shape[0])

    def reset(self, x0: np.ndarray) -> np.ndarray:
        """``x0`` ``(N, n)`` -> the states the plant is at ``(N, n)``, float64."""
        x0 = np.array(x0, dtype=np.float64)
        if x0.ndim != 2 or x0.shape[1] != self.n or x0.shape[0] < 1:
            raise PlantError(f"plant {self.name!r}: x0 must be (N, {self.n}), got {x0.shape}")
        self._count = x0.shape[0]
        return self._states(self.plant.reset(x0.copy()), "reset")

    def step(self, u: np.ndarray) -> np.ndarray:
        """``u`` ``(N, m)`` (``(N,)`` for one input) held one period -> ``(N, n)``."""
        u = np.array(u, dtype=np.float64).reshape(self._count, -1)
        if u.shape[1] != self.m:
            raise PlantError(f"plant {self.name!r}: u must be (N, {self.m}), got {u.shape}")
        return self._states(self.plant.step(u), "step")

    def _states(self, x: Any, call: str) -> np.ndarray:
        try:
            out = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise PlantError(
                f"plant {self.name!r}: {call} returned {type(x).__name__}, not an array"
            ) from None
        if out.shape != (self._count, self.n):
            raise PlantError(
                f"plant {self.name!r}: {call} returned shape {out.shape}, expected "
                f"{(self._count, self.n)}"
            )
        return out

    def __repr__(self) -> str:
        return f"CheckedPlant({self.plant!r})"
