"""How a controller reads a learned model: phi, alpha, beta, phi's Jacobian and inverse.

One mixin for the linearizing controller of any number of inputs, so every model is evaluated
the same way: in the model's own dtype and device, without gradients, and hand float64 CPU
tensors (or numpy arrays) back to the servo law.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import ControlError
from .design import _as_numpy
from .servo import chain_outputs
from .trust_region import TrustRegion

__all__ = ["LearnedMaps", "controlling_model"]


def controlling_model(model: Any) -> Any:
    """The model a controller of ``model`` runs on: the run's control checkpoint that a
    loaded model carries (``model.control_model``, see :mod:`flinn.evaluation.control_model`),
    else ``model`` itself."""
    return getattr(model, "control_model", None) or model


def default_outputs(model: Any) -> tuple[int, ...]:
    """The states a controller of ``model`` integrates unless told: those the model it runs
    on (:func:`controlling_model`) records, else the first state of each of its chains
    (``(0,)`` for one input)."""
    model = controlling_model(model)
    recorded = getattr(getattr(model, "config", None), "outputs", None)
    if recorded is not None:
        return tuple(int(i) for i in recorded)
    indices = getattr(model, "indices", None)
    return chain_outputs(indices) if indices is not None else (0,)


class LearnedMaps:
    """The maps of ``self.model`` (set by :meth:`_bind_model`) as a servo controller needs
    them: ``_phi (B, n) -> (B, n)``, ``_alpha_beta``, ``_jacobian (n,) -> (n, n)`` and
    ``_phi_inverse (n,) -> (n,)``, all float64 on the CPU."""

    model: Any
    x_eq: np.ndarray

    def _bind_model(self, model: Any, dt: float | None) -> TrustRegion:
        """Keep ``model``, refuse a sampling period other than its own; its trust region."""
        if dt is not None and not math.isclose(float(dt), float(model.dt), rel_tol=1e-9):
            raise ControlError(
                f"the model was learned at dt = {model.dt:g} s; a controller at dt = {dt:g} s "
                "is a different loop (its (A, B) holds only at the model's period)"
            )
        self.model = model
        ref = model.A
        self._dtype, self._device = ref.dtype, ref.device
        return TrustRegion.of_model(model)

    def _warn_outside(self, region: TrustRegion) -> None:
        """Warn when the equilibrium lies outside the box the model was trained on."""
        if region.known and region.outside(self.x_eq[None]).any():
            warnings.warn(
                f"x_eq = {self.x_eq.tolist()} lies outside the model's training box "
                f"[{region.x_min.tolist()}, {region.x_max.tolist()}]",
                stacklevel=3,
            )

    def _cast(self, x: Tensor) -> Tensor:
        return x.to(dtype=self._dtype, device=self._device)

    def _phi(self, x: Tensor) -> Tensor:
        with torch.no_grad():
            return self.model.phi(self._cast(x)).to(device="cpu", dtype=torch.float64)

    def _alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(alpha (batch, m), beta (batch, m, m))``; a single-input model's ``(batch,)``
        maps are the case ``m = 1``."""
        with torch.no_grad():
            alpha, beta = self.model.alpha_beta(self._cast(x))
        alpha, beta = (t.to(device="cpu", dtype=torch.float64) for t in (alpha, beta))
        if alpha.ndim == 1:
            alpha, beta = alpha[:, None], beta[:, None, None]
        return alpha, beta

    def _jacobian(self, x: np.ndarray) -> np.ndarray:
        xt = self._cast(torch.as_tensor(x))
        with torch.enable_grad():
            jac = torch.autograd.functional.jacobian(lambda v: self.model.phi(v[None])[0], xt)
        return _as_numpy(jac)

    def _phi_inverse(self, z: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            zt = self._cast(torch.as_tensor(z))[None]
            return _as_numpy(self.model.phi_inverse(zt)[0])
