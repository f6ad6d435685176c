"""The textbook feedback-linearizing controller of a known (possibly wrong) model.

The reference a learned controller is judged against: the analytic linearization
``z = (h, L_f h, ..., L_f^{n-1} h)``, ``u = (v - L_f^n h) / L_g L_f^{n-1} h`` of a model,
with the same servo law, poles or LQR weights, hold and saturation as the learned one
(:class:`~flinn.feedback.servo.ServoController`), designed on the Brunovsky chain discretised
with a zero-order hold at the controller's period.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..analytic import AnalyticLinearization
from ..errors import ControlError
from ..systems.base import ControlAffineSystem
from .servo import ServoController
from .trust_region import TrustRegion

__all__ = ["AnalyticController", "chain_zoh"]


def chain_zoh(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The Brunovsky chain ``z' = A z + B v`` held over ``dt`` s: ``A_d[i, j] = dt^(j-i) /
    (j-i)!`` (``j >= i``) and ``B_d[i] = dt^(n-i) / (n-i)!`` (rows from 0), float64."""
    a = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            a[i, j] = dt ** (j - i) / math.factorial(j - i)
    b = np.array([[dt ** (n - i) / math.factorial(n - i)] for i in range(n)])
    return a, b


class AnalyticController(ServoController):
    """The servo law through the analytic feedback linearization of ``model``.

    Args:
        model: the model the linearization is derived from: the true system (the "exact"
            reference) or a wrong one (``system.uncertain()``, the paper's baseline).
        dt: sampling (hold) period, seconds.
        output: ``h``'s state index (``h(x) = x[output]``, relative degree ``n``), default 0.
        integral: integral action on the output; default **off**: the textbook law
            ``u = alpha + beta (v_eq + K (phi(x) - phi(x_eq)))``, which relies on the model
            being right (``v_eq = 0`` at a true equilibrium of a right model).
        domain: the trust region to report flags against (e.g. the learned model's), default
            unbounded. ``u_limit=None`` saturates to its input range.
        Other arguments: as :class:`~flinn.feedback.LinearizingController`.
    """

    def __init__(
        self,
        model: ControlAffineSystem,
        dt: float,
        K: Any = None,  # noqa: N803
        *,
        poles: Sequence[complex] | np.ndarray | None = None,
        lqr: tuple[Any, Any] | None = None,
        x_eq: Any = None,
        u_limit: float | Sequence[float] | None = None,
        integral: bool = False,
        integral_pole: complex | None = None,
        integral_weight: float = 1.0,
        output: int = 0,
        feedforward: bool = True,
        domain: TrustRegion | None = None,
    ) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ControlError(f"dt must be a positive sampling period in seconds, got {dt!r}")
        n = model.n
        self.linearization = AnalyticLinearization(model, output=lambda x: x[:, output])
        self.system = model
        super().__init__(
            chain_zoh(n, float(dt)),
            float(dt),
            domain if domain is not None else TrustRegion.unbounded(n),
            K,
            poles=poles,
            lqr=lqr,
            x_eq=x_eq,
            u_limit=u_limit,
            integral=integral,
            integral_pole=integral_pole,
            integral_weight=integral_weight,
            output=output,
            feedforward=feedforward,
        )

    def _phi(self, x: Tensor) -> Tensor:
        return self.linearization.phi(x)

    def _alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor]:
        a, b = self.linearization.drift_and_gain(x)
        return -a / b, 1.0 / b

    def _jacobian(self, x: np.ndarray) -> np.ndarray:
        _, jac = self.linearization.phi_and_jacobian(torch.as_tensor(x)[None])
        return jac[0].numpy()

    def _phi_inverse(self, z: np.ndarray) -> np.ndarray:
        x = self.linearization.phi_inverse(
            torch.as_tensor(z)[None], torch.as_tensor(self.x_eq)[None], strict=False
        )
        return x[0].numpy()

    def __repr__(self) -> str:
        return (
            f"AnalyticController(model={self.system!r}, dt={self.dt:g}, "
            f"integral={self.integral}, x_eq={self.x_eq.tolist()}, u_bounds={self.u_bounds})"
        )
