"""The linearizing controller: a linear servo on the learned (A, B) run through a learned model."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .design import _pair
from .learned_maps import LearnedMaps
from .servo import ServoController

__all__ = ["LinearizingController"]


class LinearizingController(LearnedMaps, ServoController):
    """``u = sat(alpha(x) + beta(x) (v_eq + K (phi(x) - phi(x_eq)) + k_i q))`` for a learned
    model, with ``q`` the integral of the output error ``x_out - x_eq,out`` (default ``x1``).

    Through the model the closed loop is the linear ``z[k+1] = A z[k] + B v[k]`` under the
    designed state feedback; see :class:`~flinn.feedback.servo.ServoController` for the
    design options (``K``, ``poles``, ``lqr``), the call contract (``reset``, ``ctrl(x)``,
    :attr:`last_flags`) and why each part is there. It is a sampled-data controller at the
    model's period :attr:`dt`: evaluate it on the state sampled every ``dt`` seconds and hold
    ``u`` in between (zero-order hold).

    With ``integral=False`` and ``feedforward=False`` it is the paper's section V law
    ``u = alpha + beta K (phi(x) - phi(x_eq))``, which settles wherever the learned loop's
    fixed point is (:meth:`predicted_equilibrium`), not necessarily at ``x_eq``.

    **Trust region.** The model stores the box of its training states and the range of its
    training inputs (:meth:`FLNet.training_domain`). By default ``u`` is saturated to that
    input range (``u_limit=None``); a number ``L`` gives ``|u| <= L``, a pair ``(lo, hi)``
    those bounds and ``math.inf`` no saturation. After every call :attr:`last_flags` has,
    per loop, the state components outside the training box, whether the law asked for an
    input outside the training range, and whether ``u`` was clipped.

    Args:
        model: a learned :class:`~flinn.models.FLNet`.
        K: gain ``(1, n)`` acting as ``v = K (z - z_eq)`` (``(1, n + 1)``: ``[K, k_i]``).
        poles: discrete poles (``n``, or ``n + 1`` with the integrator's).
        lqr: ``(Q, R)`` weights on ``x - x_eq`` (and the integrator) and ``u - u_eq``.
        x_eq: the target equilibrium ``(n,)`` of the plant, default the origin. A warning
            when it lies outside the training box.
        u_limit: the saturation, see above.
        integral: integral action on the output (default: on for ``poles`` and ``lqr``, off
            for a ``(1, n)`` ``K``).
        integral_pole: the integrator's discrete pole when only ``n`` poles (or a
            ``(1, n)`` ``K``) are given; default three times the fastest continuous rate
            of the others (``exp(3 min Re(s) dt)``).
        integral_weight: ``Q`` weight of the integrator relative to ``Q[out, out]`` when
            ``lqr``'s ``Q`` is ``(n, n)``.
        output: index of the integrated output; default the model's ``config.outputs``
            (recorded in training with ``--outputs``), else 0 (``h = x1``).
        feedforward: the least-squares equilibrium (and reference) feed-forward ``v_eq``.
        dt: the period the caller will sample at; refused unless it is the model's.

    Attributes:
        K: float64 ``(1, n)``; k_i: the integrator gain (0 without one).
        x_eq, z_eq: float64 ``(n,)``, ``z_eq = phi(x_eq)``; v_eq: the feed-forward.
        poles: eigenvalues of the designed (augmented) learned loop.
        u_bounds: the saturation ``(lo, hi)``; region: the :class:`TrustRegion`.
        dt: the model's sampling period, seconds (the hold period).
    """

    def __init__(
        self,
        model: Any,
        K: np.ndarray | Tensor | Sequence[float] | None = None,  # noqa: N803
        *,
        poles: Sequence[complex] | np.ndarray | None = None,
        lqr: tuple[Any, Any] | None = None,
        x_eq: np.ndarray | Tensor | Sequence[float] | None = None,
        u_limit: float | Sequence[float] | None = None,
        integral: bool | None = None,
        integral_pole: complex | None = None,
        integral_weight: float = 1.0,
        output: int | None = None,
        feedforward: bool = True,
        dt: float | None = None,
    ) -> None:
        region = self._bind_model(model, dt)
        super().__init__(
            _pair(model),
            float(model.dt),
            region,
            K,
            poles=poles,
            lqr=lqr,
            x_eq=x_eq,
            u_limit=u_limit,
            integral=integral,
            integral_pole=integral_pole,
            integral_weight=integral_weight,
            output=_default_output(model) if output is None else output,
            feedforward=feedforward,
        )
        self._warn_outside(region)

    def v(self, x: Tensor | np.ndarray) -> Tensor:
        """New input ``v`` (before saturation) for ``x`` ``(batch, n)``, float64 ``(batch,)``,
        without advancing the integrator."""
        xt = self._states(x)
        z = self._phi(xt)
        q = self._q if self._q is not None and self._q.shape[0] == xt.shape[0] else 0.0
        return (
            torch.as_tensor(self.v_eq).reshape(1)
            + (z - torch.as_tensor(self.z_eq)) @ torch.as_tensor(self.K[0])
            + self.k_i * q
        )

    def __repr__(self) -> str:
        poles = ", ".join(f"{p:.4g}" for p in np.atleast_1d(self.poles))
        return (
            f"LinearizingController(n={self.n}, dt={self.dt:g}, poles=[{poles}], "
            f"integral={self.integral}, x_eq={self.x_eq.tolist()}, u_bounds={self.u_bounds})"
        )


def _default_output(model: Any) -> int:
    """The model's recorded output (a single-input model trained with ``--outputs``), else 0."""
    recorded = getattr(model.config, "outputs", None)
    return int(recorded[0]) if recorded else 0
