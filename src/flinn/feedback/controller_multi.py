"""The linearizing controller of a learned model with ``m >= 2`` inputs."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from torch import Tensor

from .design import _pair
from .learned_maps import LearnedMaps
from .servo_multi import MultiServoController, chain_outputs

__all__ = ["MultiLinearizingController"]


class MultiLinearizingController(LearnedMaps, MultiServoController):
    """``u = sat(alpha(x) + beta(x) (v_eq + K (phi(x) - phi(x_eq)) + K_i q))`` through a
    learned :class:`~flinn.models.FLNet` with ``m >= 2`` inputs (``alpha (m,)``,
    ``beta (m, m)``, ``B (n, m)``).

    The multi-input counterpart of :class:`~flinn.feedback.LinearizingController`, with the
    same options; see :class:`~flinn.feedback.servo_multi.MultiServoController` for the law
    and the shapes. ``u = ctrl(x)`` is ``(batch, m)``; ``K`` is ``(m, n)`` (``(m, n + m)``
    with the integrators).

    Args:
        model: a learned FLNet with ``model.m >= 2``.
        outputs: the state index of each integrated output, one per input; default the
            model's ``config.outputs`` (set in training from a built-in system's
            ``output_states``, e.g. the arm's joint angles ``(0, 1)``), else the first state
            of each chain of ``model.indices`` (``(0, k_1, ...)``), which is right when the
            states are ordered chain by chain (``h_i, h_i', ...``).
        u_limit: saturation per input (default: each input's training range), see
            :func:`~flinn.feedback.trust_region.input_bounds_multi`.
        dt: the period the caller will sample at; refused unless it is the model's.
        Other arguments: as :class:`~flinn.feedback.LinearizingController`.
    """

    def __init__(
        self,
        model: Any,
        K: np.ndarray | Tensor | Sequence[Sequence[float]] | None = None,  # noqa: N803
        *,
        poles: Sequence[complex] | np.ndarray | None = None,
        lqr: tuple[Any, Any] | None = None,
        x_eq: np.ndarray | Tensor | Sequence[float] | None = None,
        u_limit: Any = None,
        integral: bool | None = None,
        integral_pole: complex | None = None,
        integral_weight: float = 1.0,
        outputs: Sequence[int] | None = None,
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
            outputs=_default_outputs(model) if outputs is None else outputs,
            feedforward=feedforward,
        )
        self._warn_outside(region)

    def __repr__(self) -> str:
        poles = ", ".join(f"{p:.4g}" for p in np.atleast_1d(self.poles))
        return (
            f"MultiLinearizingController(n={self.n}, m={self.m}, dt={self.dt:g}, "
            f"poles=[{poles}], integral={self.integral}, outputs={self.outputs}, "
            f"x_eq={self.x_eq.tolist()})"
        )


def _default_outputs(model: Any) -> tuple[int, ...]:
    """The model's recorded outputs, else the first state of each of its chains."""
    recorded = getattr(model.config, "outputs", None)
    return tuple(recorded) if recorded is not None else chain_outputs(model.indices)
