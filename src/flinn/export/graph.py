"""The deployed controller as one pure function: ``(x, q) -> (u, q_next, flags)``.

:class:`ControllerGraph` freezes a :class:`~flinn.feedback.LinearizingController` in
regulation mode (target ``x_eq``) into a plain ``nn.Module`` whose only state is passed in and
out, so that ONNX, TorchScript and the numpy evaluator run exactly the same law::

    z      = phi(x)
    v      = v_eq + K (z - z_eq) + k_i q
    u_raw  = alpha(x) + beta(x) v
    u      = clip(u_raw, u_lo, u_hi)
    q_next = q + dt (x[out] - x_eq[out])     unless the clip would wind the integrator up

Flags per loop: the state components outside the training box ``(B, n)``, whether ``u_raw``
left the training input range, and whether ``u`` was clipped.

A faulty sample, where ``x`` or ``q`` holds a NaN or an infinity (a dropped sensor) or the law
gives a NaN, gets the safe input ``clip(0, u_lo, u_hi)``, keeps ``q`` (a non-finite ``q``
becomes 0, so that one bad sample does not poison the integrator), and raises every flag
but the finite, in-box states' ``x_outside``.

A model with ``m >= 2`` inputs exports through
:class:`~flinn.export.graph_multi.MultiControllerGraph`: the same names, with ``q``, ``u``,
``q_next``, ``u_outside`` and ``saturated`` of shape ``(B, m)``.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from ..errors import ArgumentError
from .numpy_runtime import safe_input

__all__ = ["ControllerGraph", "controller_constants", "faulty_rows"]

#: The ONNX/TorchScript signature, in order.
INPUTS = ("x", "q")
OUTPUTS = ("u", "q_next", "x_outside", "u_outside", "saturated")


def faulty_rows(x: Tensor, q: Tensor, u_raw: Tensor) -> Tensor:
    """``(B,)``: the samples whose ``x`` ``(B, n)`` or ``q`` (``(B,)`` or ``(B, m)``) is not
    finite, or whose ``u_raw`` (the shape of ``q``) is NaN."""
    if q.dim() == 1:
        return ~torch.isfinite(x).all(dim=1) | ~torch.isfinite(q) | torch.isnan(u_raw)
    bad_q = ~torch.isfinite(q).all(dim=1)
    return ~torch.isfinite(x).all(dim=1) | bad_q | torch.isnan(u_raw).any(dim=1)


def _finite_or(value: float, fallback: float) -> float:
    return float(value) if math.isfinite(float(value)) else fallback


def controller_constants(ctrl: Any) -> dict[str, Any]:
    """The numbers of a controller's law (JSON-ready floats and lists).

    Infinite bounds become +-3.4e38 (float32's range), which no finite input reaches.
    One input only; ``m >= 2``: :func:`~flinn.export.graph_multi.multi_controller_constants`.
    """
    if int(getattr(ctrl, "m", 1)) > 1:
        raise ArgumentError(
            f"this controller has {ctrl.m} inputs: export it with MultiControllerGraph "
            "(export_controller picks it)"
        )
    big = 3.4e38
    region = ctrl.region
    lo, hi = (float(b) for b in ctrl.u_bounds)
    return {
        "n": int(ctrl.n),
        "dt": float(ctrl.dt),
        "K": [float(k) for k in ctrl.K[0]],
        "k_i": float(ctrl.k_i),
        "integral": bool(ctrl.integral),
        "output": int(ctrl.output),
        "x_eq": [float(v) for v in ctrl.x_eq],
        "z_eq": [float(v) for v in ctrl.z_eq],
        "v_eq": float(torch.as_tensor(ctrl.v_eq).reshape(-1)[0]),
        "u_bounds": [_finite_or(lo, -big), _finite_or(hi, big)],
        "x_min": [_finite_or(v, -big) for v in region.x_min],
        "x_max": [_finite_or(v, big) for v in region.x_max],
        "u_min": _finite_or(region.u_min, -big),
        "u_max": _finite_or(region.u_max, big),
    }


class ControllerGraph(nn.Module):
    """A linearizing controller's regulation law as a stateless module (see the module doc).

    ``forward(x (B, n), q (B,))`` returns ``(u (B,), q_next (B,), x_outside (B, n),
    u_outside (B,), saturated (B,))``, the flags as 0/1 in the model's dtype. Runs in the
    model's dtype (float32 for a default model).
    """

    def __init__(self, ctrl: Any) -> None:
        super().__init__()
        self.model = ctrl.model
        c = controller_constants(ctrl)
        self.constants = c
        dtype = ctrl.model.A.dtype

        def buffer(name: str, value: Any) -> None:
            self.register_buffer(name, torch.as_tensor(value, dtype=dtype))

        buffer("K", c["K"])
        buffer("z_eq", c["z_eq"])
        buffer("x_min", c["x_min"])
        buffer("x_max", c["x_max"])
        self.k_i, self.v_eq, self.dt = c["k_i"], c["v_eq"], c["dt"]
        self.y_eq, self.output, self.integral = c["x_eq"][c["output"]], c["output"], c["integral"]
        self.lo, self.hi = c["u_bounds"]
        self.u_min, self.u_max = c["u_min"], c["u_max"]

    def forward(self, x: Tensor, q: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        z = self.model.phi(x)
        v = self.v_eq + (z - self.z_eq) @ self.K + self.k_i * q
        beta = self.model.beta(x)
        u_raw = self.model.alpha(x) + beta * v
        u = torch.clamp(u_raw, self.lo, self.hi)
        err = x[:, self.output] - self.y_eq
        if self.integral:
            push = beta * self.k_i * err
            wind = ((u_raw > self.hi) & (push > 0)) | ((u_raw < self.lo) & (push < 0))
            q_next = q + torch.where(wind, torch.zeros_like(err), self.dt * err)
        else:
            q_next = q * 0.0
        bad = faulty_rows(x, q, u_raw)
        u = torch.where(bad, torch.full_like(u, float(safe_input(self.lo, self.hi))), u)
        kept = torch.where(torch.isfinite(q), q, torch.zeros_like(q))
        q_next = torch.where(bad, kept, q_next)
        x_outside = (~((x >= self.x_min) & (x <= self.x_max))).to(x.dtype)
        u_outside = ((u_raw < self.u_min) | (u_raw > self.u_max) | bad).to(x.dtype)
        saturated = ((u != u_raw) | bad).to(x.dtype)
        return u, q_next, x_outside, u_outside, saturated
