"""The linearizing controller: a linear state feedback on (A, B) run through a learned model."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import ControlError
from .design import _as_numpy, _pair, place_gain

__all__ = ["LinearizingController"]


class LinearizingController:
    """The paper's law ``u = alpha(x) + beta(x) K (phi(x) - phi(x_eq))`` for a learned model.

    Through the model, the closed loop is (ideally) the linear
    ``z[k+1] = (A + B K) z[k] - B K z_eq``. ``K = 0`` (the default) gives ``v = 0``, i.e.
    ``u = alpha(x)``: the paper's "before" case, where the closed loop is the learned
    ``z[k+1] = A z[k]``. It is a sampled-data controller: evaluate it on the state sampled
    every :attr:`dt` seconds and hold ``u`` in between (zero-order hold).

    Whether the true system then settles at ``x_eq`` depends on the model: the learned
    linear loop settles where ``(I - A - B K) z = -B K z_eq``, which is ``z_eq`` only if
    ``A z_eq = z_eq`` (with ``K = 0``: at ``z = 0``, i.e. ``phi^{-1}(0)``, whatever
    ``x_eq``). :meth:`predicted_equilibrium` reports where the model says it settles.

    Args:
        model: a learned :class:`~flinn.models.FLNet`.
        K: gain ``(1, n)`` (or ``(n,)``) acting as ``v = K (z - z_eq)``; exclusive with
            ``poles``.
        poles: ``n`` discrete poles to place with :func:`place_gain` on the model's ``(A, B)``.
        x_eq: target state ``(n,)``, default the origin.
        u_limit: optional symmetric input saturation, ``|u| <= u_limit`` (input units).

    Attributes:
        K: float64 ``(1, n)``.
        x_eq, z_eq: float64 ``(n,)``, ``z_eq = phi(x_eq)``.
        poles: eigenvalues of the learned ``A + B K`` ``(n,)`` (the requested poles when
            placed, the learned ``A``'s when ``K = 0``).
        u_limit: the saturation, or None.
        dt: the model's sampling period, seconds (the hold period).
    """

    def __init__(
        self,
        model: Any,
        K: np.ndarray | Tensor | Sequence[float] | None = None,  # noqa: N803
        *,
        poles: Sequence[complex] | np.ndarray | None = None,
        x_eq: np.ndarray | Tensor | Sequence[float] | None = None,
        u_limit: float | None = None,
    ) -> None:
        n = int(model.n)
        if K is not None and poles is not None:
            raise ControlError("give either K or poles, not both")
        if poles is not None:
            K = place_gain(model, poles)  # noqa: N806
        if K is None:
            gain = np.zeros((1, n))
        else:
            gain = _as_numpy(K)
            if gain.shape == (n,):
                gain = gain[None, :]
            if gain.shape != (1, n) or not np.isfinite(gain).all():
                raise ControlError(f"K must be a finite (1, {n}) gain, got shape {gain.shape}")
        eq = np.zeros(n) if x_eq is None else _as_numpy(x_eq).reshape(-1)
        if eq.shape != (n,) or not np.isfinite(eq).all():
            raise ControlError(f"x_eq must be a finite state of {n} values, got shape {eq.shape}")
        if u_limit is not None and not (
            isinstance(u_limit, (int, float)) and math.isfinite(u_limit) and u_limit > 0
        ):
            raise ControlError(f"u_limit must be a positive number or None, got {u_limit!r}")
        self.model = model
        self.K = gain
        self.x_eq = eq
        self.u_limit = None if u_limit is None else float(u_limit)
        self.dt = float(model.dt)
        a, b = _pair(model)
        self._a, self._b = a, b
        self.poles = np.linalg.eigvals(a + b @ gain)
        with torch.no_grad():
            ref = model.A  # the model's dtype and device
            x_eq_t = torch.as_tensor(eq, dtype=ref.dtype, device=ref.device)[None]
            self._z_eq = model.phi(x_eq_t)[0]
        self._k = torch.as_tensor(gain[0], dtype=ref.dtype, device=ref.device)
        self.z_eq = _as_numpy(self._z_eq)

    def _states(self, x: Tensor | np.ndarray) -> Tensor:
        x = torch.as_tensor(x)
        if x.ndim != 2 or x.shape[1] != self.K.shape[1]:
            n = self.K.shape[1]
            raise ControlError(f"x must have shape (batch, {n}), got {tuple(x.shape)}")
        return x.to(dtype=self._k.dtype, device=self._k.device)

    def v(self, x: Tensor | np.ndarray) -> Tensor:
        """New input ``v = K (phi(x) - z_eq)``, float64 ``(batch,)`` for ``x`` ``(batch, n)``."""
        x = self._states(x)
        with torch.no_grad():
            return ((self.model.phi(x) - self._z_eq) @ self._k).to(torch.float64)

    def __call__(self, x: Tensor | np.ndarray) -> Tensor:
        """Input ``u = alpha(x) + beta(x) v`` (saturated if ``u_limit``), float64 ``(batch,)``."""
        x = self._states(x)
        with torch.no_grad():
            v = (self.model.phi(x) - self._z_eq) @ self._k
            u = self.model.v_to_input(x, v).to(torch.float64)
        if self.u_limit is not None:
            u = u.clamp(-self.u_limit, self.u_limit)
        return u

    def predicted_equilibrium(self) -> np.ndarray | None:
        """Where the learned closed loop settles, ``phi^{-1}(z*)`` float64 ``(n,)``, with
        ``(I - A - B K) z* = -B K z_eq``; None if ``A + B K`` has an eigenvalue at 1 (no
        unique equilibrium). Far from :attr:`x_eq` means the model does not hold ``x_eq``
        still under ``v = 0``, and the true system will miss it too."""
        n = self.K.shape[1]
        m = np.eye(n) - self._a - self._b @ self.K
        if np.linalg.cond(m) > 1e12:
            return None
        z_star = np.linalg.solve(m, -(self._b @ self.K @ self.z_eq))
        with torch.no_grad():
            z_t = torch.as_tensor(z_star, dtype=self._k.dtype, device=self._k.device)[None]
            return _as_numpy(self.model.phi_inverse(z_t)[0])

    def __repr__(self) -> str:
        poles = ", ".join(f"{p:.4g}" for p in np.atleast_1d(self.poles))
        return (
            f"LinearizingController(n={self.K.shape[1]}, dt={self.dt:g}, poles=[{poles}], "
            f"x_eq={self.x_eq.tolist()}, u_limit={self.u_limit})"
        )
