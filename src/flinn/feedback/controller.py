"""The linearizing controller: a linear servo on the learned (A, B) run through a learned model."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from .design import _pair
from .learned_maps import LearnedMaps, controlling_model, default_outputs
from .servo import ServoController, ServoDesign

if TYPE_CHECKING:  # typing.Unpack is Python 3.11+; annotations are strings here
    from typing_extensions import Unpack

__all__ = ["LinearizingController", "MultiLinearizingController"]


class LinearizingController(LearnedMaps, ServoController):
    """``u = sat(alpha(x) + beta(x) (v_eq + K (phi(x) - phi(x_eq)) + K_i q))`` for a learned
    model with ``m >= 1`` inputs, with ``q`` the integrals of the output errors
    ``x[outputs] - x_eq[outputs]`` (default :func:`~flinn.feedback.default_outputs`: the
    model's recorded outputs, else ``x1`` for one input).

    Through the model the closed loop is the linear ``z[k+1] = A z[k] + B v[k]`` under the
    designed state feedback; see :class:`~flinn.feedback.servo.ServoController` for the
    design options (``K``, ``poles``, ``poles_per_second``, ``lqr``), the call contract
    (``reset``, ``ctrl(x)``, :attr:`last_flags`) and why each part is there. It is a
    sampled-data controller at the model's period :attr:`dt`: evaluate it on the state sampled
    every ``dt`` seconds and hold ``u`` in between (zero-order hold). ``u = ctrl(x)`` is
    ``(batch,)`` for a single-input model and ``(batch, m)`` for ``m >= 2``.

    With ``integral=False`` and ``feedforward=False`` it is the paper's section V law
    ``u = alpha + beta K (phi(x) - phi(x_eq))``, which settles wherever the learned loop's
    fixed point is (:meth:`predicted_equilibrium`), not necessarily at ``x_eq``.

    **Trust region.** The model stores the box of its training states and the range of its
    training inputs (:meth:`FLNet.training_domain`). By default ``u`` is saturated to that
    input range (``u_limit=None``); see :func:`~flinn.feedback.trust_region.input_bounds` for
    the other forms. After every call :attr:`last_flags` has, per loop, the state components
    outside the training box, whether the law asked for an input outside the training range,
    and whether ``u`` was clipped.

    Args:
        model: a learned :class:`~flinn.models.FLNet`; a loaded run's model that carries
            its control checkpoint (``model.control_model``) gives the law of that one.
        K: gain ``(m, n)`` acting as ``v = K (z - z_eq)`` (``(m, n + m)``: ``[K, K_i]``).
        poles: discrete poles (``n``, or ``n + m`` with the integrators').
        poles_per_second: the same as continuous poles, 1/s (converted to ``exp(s dt)``).
        lqr: ``(Q, R)`` weights on ``x - x_eq`` (and the integrators) and ``u - u_eq``.
        x_eq: the target equilibrium ``(n,)`` of the plant, default the origin. A warning
            when it lies outside the training box.
        u_limit: the saturation, see above.
        integral: integral action on the outputs (default: on for ``poles`` and ``lqr``, off
            for an ``(m, n)`` ``K``).
        integral_pole: the integrators' discrete pole when only ``n`` poles (or an
            ``(m, n)`` ``K``) are given; default three times the fastest continuous rate
            of the others (``exp(3 min Re(s) dt)``).
        integral_weight: ``Q`` weight of an integrator relative to ``Q[out, out]`` when
            ``lqr``'s ``Q`` is ``(n, n)``.
        outputs: the state index of each integrated output, one per input; default the
            model's ``config.outputs`` (recorded in training: ``--outputs``, or a built-in
            system's ``output_states``, e.g. the arm's joint angles ``(0, 1)``), else the
            first state of each chain of ``model.indices`` (``(0, k_1, ...)``; ``(0,)`` for
            one input).
        output: one input's output index (the single-input spelling of ``outputs``).
        feedforward: the least-squares equilibrium (and reference) feed-forward ``v_eq``.
        dt: the period the caller will sample at; refused unless it is the model's.

    Attributes:
        K: float64 ``(m, n)``; K_i: ``(m, m)`` (zeros without integrators); k_i: one
            input's integrator gain.
        x_eq, z_eq: float64 ``(n,)``, ``z_eq = phi(x_eq)``; v_eq: the feed-forward.
        poles: eigenvalues of the designed (augmented) learned loop, discrete.
        u_bounds: the saturation ``(lo, hi)``; region: the :class:`TrustRegion`.
        dt: the model's sampling period, seconds (the hold period).
    """

    def __init__(
        self,
        model: Any,
        K: np.ndarray | Tensor | Sequence[Any] | None = None,  # noqa: N803
        *,
        dt: float | None = None,
        **design: Unpack[ServoDesign],
    ) -> None:
        model = controlling_model(model)
        region = self._bind_model(model, dt)
        if design.get("outputs") is None and design.get("output") is None:
            design["outputs"] = default_outputs(model)
        super().__init__(_pair(model), float(model.dt), region, K, **design)
        self._warn_outside(region)

    def v(self, x: Tensor | np.ndarray) -> Tensor:
        """New input ``v`` (before saturation) for ``x`` ``(batch, n)``, float64 ``(batch,)``
        for one input (``(batch, m)`` else), without advancing the integrators."""
        xt = self._states(x)
        z = self._phi(xt)
        q = self._q
        if q is None or q.shape[0] != xt.shape[0]:
            q = torch.zeros(xt.shape[0], self.m, dtype=torch.float64)
        v = (
            torch.as_tensor(self._v_eq)[None]
            + (z - torch.as_tensor(self.z_eq)) @ torch.as_tensor(self.K).T
            + q @ torch.as_tensor(self.K_i).T
        )
        return self._edge(v)

    def __repr__(self) -> str:
        poles = ", ".join(f"{p:.4g}" for p in np.atleast_1d(self.poles))
        inputs = f", m={self.m}, outputs={self.outputs}" if self.m > 1 else ""
        return (
            f"LinearizingController(n={self.n}{inputs}, dt={self.dt:g}, poles=[{poles}], "
            f"integral={self.integral}, x_eq={self.x_eq.tolist()}, u_bounds={self.u_bounds})"
        )


#: The ``m >= 2`` spelling of :class:`LinearizingController` (one class for every ``m``).
MultiLinearizingController = LinearizingController
