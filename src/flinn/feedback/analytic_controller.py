"""The textbook feedback-linearizing controller of a known (possibly wrong) model, for
``m >= 1`` inputs.

For ``x' = f(x) + G(x) u`` with ``m`` inputs and outputs ``h_i(x) = x[outputs[i]]`` of vector
relative degree ``(r_1, ..., r_m)`` summing to ``n`` (:mod:`flinn.analytic`), the
coordinates ``z = (h_1, L_f h_1, ..., L_f^{r_1 - 1} h_1, h_2, ...)`` and the input
``u = A(x)^{-1} (v - b(x))`` (decoupling matrix ``A``, drift ``b``) turn the model into the
block Brunovsky chain of indices ``r``. One input is the case ``m = 1``:
``z = (h, L_f h, ..., L_f^{n-1} h)``, ``u = (v - L_f^n h) / L_g L_f^{n-1} h``. With the servo
law of :class:`~flinn.feedback.servo.ServoController` (the same poles or LQR weights, hold and
saturation as the learned controller), designed on that chain held over ``dt``
(:func:`flinn.brunovsky.block_brunovsky_zoh`), this is the reference a learned controller is
judged against: of the true model ("exact") or of ``system.uncertain()`` ("wrong").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from ..analytic import (
    AnalyticLinearization,
    check_decoupling,
    state_output,
    vector_relative_degree,
)
from ..brunovsky import block_brunovsky_zoh
from ..errors import ControlError, FlinnError
from .servo import ServoController, ServoDesign
from .trust_region import TrustRegion

if TYPE_CHECKING:  # typing.Unpack is Python 3.11+; annotations are strings here
    from typing_extensions import Unpack

__all__ = ["AnalyticController", "BlockLinearization", "MultiAnalyticController"]

# States drawn from the initial box to check the relative degree and the decoupling matrix.
_CHECK_SAMPLES = 64


class BlockLinearization:
    """``z = phi(x)``, ``phi^{-1}`` and ``u = A(x)^{-1} (v - b(x))`` of a model with ``m >= 1``
    inputs, on state outputs, checked where it is built (a controller's view of
    :class:`~flinn.analytic.AnalyticLinearization`).

    Args:
        system: the model (true or wrong).
        outputs: state indices of the outputs, one per input; default
            ``system.output_states`` (``(0,)``, ``h = x1``, for one input).

    Attributes:
        relative_degree: ``(r_1, ..., r_m)``, summing to ``n`` (checked, with an invertible
            decoupling matrix, on states drawn from ``system.initial_box``, seed 0).
    """

    def __init__(self, system: Any, outputs: Sequence[int] | None = None) -> None:
        self.system = system
        self.outputs = tuple(system.output_states if outputs is None else outputs)
        if len(self.outputs) != system.m:
            raise ControlError(
                f"outputs: give {system.m} state indices (one per input), got {self.outputs!r}"
            )
        self._h = tuple(state_output(i) for i in self.outputs)
        gen = torch.Generator().manual_seed(0)
        samples = system.sample_initial_states(_CHECK_SAMPLES, gen)
        try:
            rel = vector_relative_degree(system, samples, self._h)
            if sum(rel) != system.n:
                raise ControlError(
                    f"the outputs {self.outputs} have relative degree {rel}, summing to "
                    f"{sum(rel)} < n = {system.n}: no full-state linearization"
                )
            check_decoupling(system, samples, rel, self._h)
        except ControlError:
            raise
        except FlinnError as exc:
            raise ControlError(str(exc)) from None
        self.relative_degree = rel
        # z, its Jacobian, b and A: the linearization of flinn.analytic, on these outputs.
        self._maps = AnalyticLinearization(system, self._h, rel)

    def phi_and_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(phi(x) (batch, n), d phi / d x (batch, n, n))`` for float64 ``x`` ``(batch, n)``."""
        z, jac = self._maps.phi_and_jacobian(x)
        return z.detach(), jac.detach()

    def phi(self, x: Tensor) -> Tensor:
        """``z = phi(x)``, float64 ``(batch, n)``."""
        return self._maps.phi(x).detach()

    def alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``alpha = -A^{-1} b`` ``(batch, m)`` and ``beta = A^{-1}`` ``(batch, m, m)``, so that
        ``u = alpha + beta v`` gives ``y^{(r)} = v``."""
        drift, matrix = self._maps.drift_and_matrix(x)
        beta = torch.linalg.inv(matrix.detach())
        return -(beta @ drift.detach()[..., None])[..., 0], beta

    def phi_inverse(self, z: Tensor, guess: Tensor) -> Tensor:
        """``x`` ``(batch, n)`` with ``phi(x) = z`` by damped Newton from ``guess``
        (:meth:`flinn.analytic.AnalyticLinearization.phi_inverse`).

        Raises:
            ControlError: no convergence (one line, with the largest residual).
        """
        try:
            return self._maps.phi_inverse(z.detach().to(torch.float64), guess.detach())
        except FlinnError as exc:
            raise ControlError(str(exc)) from None


class AnalyticController(ServoController):
    """The servo law through the analytic (block) linearization of ``model``, any ``m``.

    Args:
        model: the model the linearization is derived from: the true system (the "exact"
            reference) or a wrong one (``system.uncertain()``, the paper's baseline).
        dt: sampling (hold) period, seconds.
        outputs: state index of each output, default ``model.output_states`` (``(0,)``,
            ``h = x1``, for one input); ``output``: one input's index, the older spelling.
        integral: integral action on the outputs; default **off**: the textbook law
            ``u = alpha + beta (v_eq + K (phi(x) - phi(x_eq)))``, which relies on the model
            being right (``v_eq = 0`` at a true equilibrium of a right model).
        domain: the trust region to report flags against (e.g. the learned model's), default
            unbounded. ``u_limit=None`` saturates to its input range.
        Other arguments: as :class:`~flinn.feedback.LinearizingController` (``poles``
            discrete, ``poles_per_second`` continuous in 1/s).
    """

    def __init__(
        self,
        model: Any,
        dt: float,
        K: Any = None,  # noqa: N803
        *,
        domain: TrustRegion | None = None,
        **design: Unpack[ServoDesign],
    ) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ControlError(f"dt must be a positive sampling period in seconds, got {dt!r}")
        outputs, output = design.pop("outputs", None), design.pop("output", None)
        if output is not None:
            if outputs is not None:
                raise ControlError("give outputs or output, not both")
            outputs = (output,)
        self.linearization = BlockLinearization(model, outputs)
        self.system = model
        n, m = model.n, model.m
        design.setdefault("integral", False)  # the textbook law unless asked
        super().__init__(
            block_brunovsky_zoh(self.linearization.relative_degree, float(dt)),
            float(dt),
            domain if domain is not None else TrustRegion.unbounded(n, m),
            K,
            outputs=self.linearization.outputs,
            **design,
        )

    def _phi(self, x: Tensor) -> Tensor:
        return self.linearization.phi(x)

    def _alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor]:
        return self.linearization.alpha_beta(x)

    def _jacobian(self, x: np.ndarray) -> np.ndarray:
        _, jac = self.linearization.phi_and_jacobian(torch.as_tensor(x, dtype=torch.float64)[None])
        return jac[0].numpy()

    def _phi_inverse(self, z: np.ndarray) -> np.ndarray:
        x = self.linearization.phi_inverse(
            torch.as_tensor(z)[None], torch.as_tensor(self.x_eq)[None]
        )
        return x[0].numpy()

    def __repr__(self) -> str:
        return (
            f"AnalyticController(model={self.system!r}, dt={self.dt:g}, "
            f"integral={self.integral}, x_eq={self.x_eq.tolist()}, u_bounds={self.u_bounds})"
        )


#: The ``m >= 2`` spelling of :class:`AnalyticController` (one class for every ``m``).
MultiAnalyticController = AnalyticController
