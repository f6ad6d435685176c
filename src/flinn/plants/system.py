"""A built-in (or any flinn) control-affine system as a plant: RK4 under a zero-order hold."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import PlantError
from ..simulate import rk4, rk4_step
from ..systems.registry import is_multi_input

__all__ = ["SystemPlant"]


class SystemPlant:
    """``system`` sampled every ``dt`` seconds: each :meth:`step` holds ``u`` and integrates
    ``x' = f(x) + g(x) u`` with ``substeps`` classic RK4 steps (:func:`flinn.simulate.rk4`).

    The plant whose model flinn knows: :attr:`system` is what ``flinn control`` builds its
    analytic laws from. Its state box is the system's ``initial_box``; its input range is
    unbounded (``input_range`` to give one), the controllers saturate to their own.

    Args:
        system: a :class:`~flinn.systems.base.ControlAffineSystem` (any number of inputs).
        dt: the hold period, seconds (the model's).
        substeps: RK4 steps per period.
        input_range: ``(low, high)`` per input, default unbounded.
    """

    def __init__(self, system: Any, dt: float, substeps: int = 10, input_range: Any = None) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise PlantError(f"dt must be a positive period in seconds, got {dt!r}")
        if isinstance(substeps, bool) or not (isinstance(substeps, int) and substeps >= 1):
            raise PlantError(f"substeps must be a positive integer, got {substeps!r}")
        self.system = system
        self.dt = float(dt)
        self.substeps = substeps
        self.name = getattr(system, "name", "") or type(system).__name__
        self.state_names = tuple(system.state_names)
        self.state_box = tuple(np.asarray(b, dtype=np.float64) for b in system.initial_box)
        self.multi = is_multi_input(system)
        m = system.m if self.multi else 1
        self.input_range = input_range or (np.full(m, -np.inf), np.full(m, np.inf))
        self._x = torch.zeros(0, system.n, dtype=torch.float64)

    def reset(self, x0: np.ndarray) -> np.ndarray:
        """Start the loops at ``x0`` ``(N, n)``, exactly."""
        self._x = torch.as_tensor(np.asarray(x0, dtype=np.float64)).clone()
        return self._x.numpy().copy()

    def step(self, u: np.ndarray) -> np.ndarray:
        """One held period for every loop still finite; a loop that blows up is NaN."""
        x, ut = self._x, torch.as_tensor(np.asarray(u, dtype=np.float64))
        lo, hi = (torch.as_tensor(b) for b in self.input_range)
        ut = torch.minimum(torch.maximum(ut, lo), hi)
        ok = torch.isfinite(x).all(dim=1) & torch.isfinite(ut).all(dim=1)
        out = torch.full_like(x, math.nan)
        if bool(ok.any()):
            if self.multi:
                nxt = _period_multi(self.system, x[ok], ut[ok], self.dt, self.substeps)
            else:
                nxt = _period(self.system, x[ok], ut[ok, 0], self.dt, self.substeps)
            out[ok] = nxt
        self._x = out
        return out.numpy().copy()

    def __repr__(self) -> str:
        return f"SystemPlant({self.name!r}, dt={self.dt:g}, substeps={self.substeps})"


def _period(system: Any, x: Tensor, u: Tensor, dt: float, substeps: int) -> Tensor:
    """One held-input period of a single-input system, states ``(M, n)``, ``u`` ``(M,)``;
    a row that blew up is NaN."""

    # The input as a held table (N, 2): the same floats at every RK4 stage as a constant
    # u_fn, without evaluating it at each stage's time.
    table = u[:, None].expand(-1, 2)
    try:
        return rk4(system, x, table, dt, 1, substeps, hold="zoh")[:, 1]
    except FloatingPointError:
        pass
    # Rare path: redo the period one trajectory at a time to know which blew up.
    out = torch.full_like(x, math.nan)
    for i in range(len(x)):
        try:
            out[i] = rk4(system, x[i : i + 1], table[i : i + 1], dt, 1, substeps, hold="zoh")[0, 1]
        except FloatingPointError:
            pass
    return out


def _period_multi(system: Any, x: Tensor, u: Tensor, dt: float, substeps: int) -> Tensor:
    """One held-input period of an ``m``-input system, ``u`` ``(M, m)``; a row that blew
    up is NaN."""
    h = dt / substeps
    with torch.inference_mode():
        for j in range(substeps):
            x = rk4_step(lambda t, xx: system.dynamics(xx, u), j * h, x, h)
    return torch.where(torch.isfinite(x).all(dim=1)[:, None], x, math.nan)
