"""The trust region of a learned controller: the states and inputs its model was trained on.

A learned linearisation is only evidence inside the data it was fitted to. A controller that
must be trusted on hardware therefore knows that domain, saturates its input to the training
range by default, and says, sample by sample, when the loop has left it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..errors import ControlError

__all__ = ["DomainFlags", "TrustRegion", "input_bounds"]


@dataclass(frozen=True)
class TrustRegion:
    """The training domain: a box of states and an input range (``+-inf`` where unknown).

    Attributes:
        x_min, x_max: float64 ``(n,)``, the smallest and largest training state per component.
        u_min, u_max: the smallest and largest training input (input units): floats for one
            input, float64 ``(m,)`` (one range per input) for ``m >= 2``.
    """

    x_min: np.ndarray
    x_max: np.ndarray
    u_min: float | np.ndarray
    u_max: float | np.ndarray

    @classmethod
    def unbounded(cls, n: int, m: int = 1) -> TrustRegion:
        """No known domain: every state and input is inside (input bounds floats for one
        input, ``(m,)`` arrays for ``m >= 2``)."""
        if m == 1:
            return cls(np.full(n, -np.inf), np.full(n, np.inf), -math.inf, math.inf)
        return cls(np.full(n, -np.inf), np.full(n, np.inf), np.full(m, -np.inf), np.full(m, np.inf))

    @classmethod
    def of_model(cls, model: Any) -> TrustRegion:
        """The domain a model stores (``FLNet.training_domain``), unbounded if it has none
        (a model built by hand, or a checkpoint saved before the domain was stored)."""
        m = int(getattr(model, "m", 1))
        if not hasattr(model, "training_domain"):
            return cls.unbounded(int(model.n), m)
        x_min, x_max, u_min, u_max = (
            t.detach().cpu().to(torch.float64).numpy() for t in model.training_domain()
        )
        if m > 1:
            return cls(x_min.reshape(-1), x_max.reshape(-1), u_min.reshape(-1), u_max.reshape(-1))
        return cls(x_min.reshape(-1), x_max.reshape(-1), float(u_min), float(u_max))

    @property
    def m(self) -> int:
        """Number of inputs (1 when the input range is a pair of floats)."""
        return int(np.size(self.u_min))

    @property
    def n(self) -> int:
        """State dimension."""
        return int(self.x_min.shape[0])

    @property
    def known(self) -> bool:
        """True when the state box is finite (the model stored its training domain)."""
        return bool(np.isfinite(self.x_min).all() and np.isfinite(self.x_max).all())

    def outside(self, x: np.ndarray) -> np.ndarray:
        """``(batch, n)`` bool: which components of states ``x`` ``(batch, n)`` leave the box."""
        return (x < self.x_min) | (x > self.x_max)

    def flags(self, x: Any, u: Any) -> DomainFlags:
        """Trust-region flags of logged or predicted samples: states ``x`` ``(..., n)`` and
        inputs ``u`` ``(...)`` (``(..., m)`` for ``m >= 2`` inputs; e.g. ``flinn predict``'s),
        nothing saturated."""
        xa = np.asarray(torch.as_tensor(x).detach().cpu().to(torch.float64))
        ua = np.asarray(torch.as_tensor(u).detach().cpu().to(torch.float64))
        inputs = (self.m,) if self.m > 1 else ()  # one input: u has x's leading shape
        if xa.shape[-1:] != (self.n,) or ua.shape != (*xa.shape[:-1], *inputs):
            shape = f"shape (..., {self.m})" if self.m > 1 else "its leading shape"
            raise ControlError(
                f"x must have shape (..., {self.n}) and u {shape}, got {xa.shape} and {ua.shape}"
            )
        return DomainFlags(
            x_outside=self.outside(xa),
            u_outside=(ua < self.u_min) | (ua > self.u_max),
            saturated=np.zeros(ua.shape, dtype=bool),
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``None`` for an unknown bound)."""

        def bound(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        if self.m > 1:
            u_min: Any = [bound(v) for v in np.asarray(self.u_min)]
            u_max: Any = [bound(v) for v in np.asarray(self.u_max)]
        else:
            u_min, u_max = bound(self.u_min), bound(self.u_max)
        return {
            "x_min": [bound(v) for v in self.x_min],
            "x_max": [bound(v) for v in self.x_max],
            "u_min": u_min,
            "u_max": u_max,
        }


@dataclass(frozen=True)
class DomainFlags:
    """Where one controller call left the trust region, per parallel loop.

    Attributes:
        x_outside: ``(batch, n)`` bool, state component outside the training box.
        u_outside: ``(batch,)`` bool, the input the law asked for (before saturation) is
            outside the training input range; ``(batch, m)``, per input, for ``m >= 2``.
        saturated: ``(batch,)`` bool, the applied input was clipped to the limits;
            ``(batch, m)``, per input, for ``m >= 2``.
    """

    x_outside: np.ndarray
    u_outside: np.ndarray
    saturated: np.ndarray

    @property
    def out_of_domain(self) -> np.ndarray:
        """``(batch,)`` bool: the state left the box or an input left the training range."""
        u_out = self.u_outside
        if u_out.ndim == self.x_outside.ndim:  # per input (m >= 2): any input
            u_out = u_out.any(axis=-1)
        return self.x_outside.any(axis=-1) | u_out


def input_bounds(
    u_limit: Any, region: TrustRegion, m: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The saturation ``(lo (m,), hi (m,))``, float64, for a controller's ``u_limit``
    (``m`` inputs, default ``region.m``).

    * ``None`` (the default): the training input range of each input (no saturation of an
      input whose range the model does not know);
    * a positive number ``L``: ``[-L, L]`` for every input; ``math.inf`` switches it off;
    * ``m >= 2`` positive numbers ``(L_1, ..., L_m)``: ``[-L_j, L_j]`` per input (so for two
      inputs a flat pair means two symmetric limits, not ``(lo, hi)``);
    * ``(lo, hi)`` with ``lo < hi``: two numbers for one input, two sequences of ``m``
      values (shape ``(2, m)``) for any ``m``.
    """
    m = region.m if m is None else int(m)
    if u_limit is None:
        lo = np.broadcast_to(np.asarray(region.u_min, dtype=np.float64), (m,)).copy()
        hi = np.broadcast_to(np.asarray(region.u_max, dtype=np.float64), (m,)).copy()
        return lo, hi
    forms = (
        "a positive number, a pair (lo, hi) or None"
        if m == 1
        else f"a positive number, {m} positive numbers (one per input), (lo, hi) of shape "
        f"(2, {m}) or None"
    )
    try:
        given = np.asarray(u_limit, dtype=np.float64)
    except (TypeError, ValueError):
        given = np.full(3, np.nan)
    if m == 1 and given.shape == (2,):
        given = given[:, None]  # one input's (lo, hi)
    if given.ndim == 0 or (m > 1 and given.shape == (m,)):
        limit = np.broadcast_to(given, (m,)).copy()
        if not (limit > 0).all() or isinstance(u_limit, bool):
            raise ControlError(f"u_limit must be {forms}, got {u_limit!r}")
        return -limit, limit
    if given.shape != (2, m) or np.isnan(given).any():
        raise ControlError(f"u_limit must be {forms}, got {u_limit!r}")
    lo, hi = given[0].copy(), given[1].copy()
    if not (lo < hi).all():
        if m == 1:
            raise ControlError(f"u_limit (lo, hi) needs lo < hi, got ({lo[0]:g}, {hi[0]:g})")
        raise ControlError(f"u_limit (lo, hi) needs lo < hi for every input, got {given.tolist()}")
    return lo, hi
