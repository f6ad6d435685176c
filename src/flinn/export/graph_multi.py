"""The deployed controller for ``m >= 2`` inputs: ``(x (B, n), q (B, m)) -> (u (B, m), ...)``.

:class:`MultiControllerGraph` freezes a
:class:`~flinn.feedback.controller_multi.MultiLinearizingController` in regulation mode
(target ``x_eq``) into a stateless ``nn.Module``, the multi-input counterpart of
:class:`~flinn.export.graph.ControllerGraph`, with the same input and output names::

    z      = phi(x)                                                  (B, n)
    v      = v_eq + (z - z_eq) K^T + q K_i^T                         (B, m), K (m, n), K_i (m, m)
    u_raw  = alpha(x) + beta(x) v                                    (B, m), beta (B, m, m)
    u      = min(max(u_raw, lo), hi)                                 per input
    q_next = q + dt (x[:, outputs] - x_eq[outputs])                  one integrator per output

except that integrator ``i`` keeps its value at a sample where its increment would push
some clipped input further beyond its limit: ``push[b, j, i] = (beta K_i)[b, j, i] err[b, i]``
with ``u_raw[b, j] > hi[j]`` and ``push > 0`` (or ``< lo[j]`` and ``< 0``), exactly
:meth:`~flinn.feedback.servo_multi.MultiServoController._winds`. Without integral action
``q_next`` is zero. Flags: ``x_outside (B, n)``, ``u_outside (B, m)`` (``u_raw`` outside
each input's training range), ``saturated (B, m)``, as 0/1 in the model's dtype. A faulty
sample (a non-finite ``x`` or ``q``, or a NaN ``u_raw``) follows
:class:`~flinn.export.graph.ControllerGraph`'s rule, per input.

:class:`GainGraph` is ``alpha (B, m)`` and ``beta (B, m, m)`` of the model written with
matrix products only: the model's :class:`~flinn.models.input_gain.InvertibleGain` fills
``L`` and ``U`` by indexed assignment, which the ONNX exporter turns into an invalid graph.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from .graph import faulty_rows
from .numpy_runtime import safe_input

__all__ = ["GainGraph", "MultiControllerGraph", "multi_controller_constants"]

_BIG = 3.4e38  # float32's range: an infinite bound that no finite input reaches


def _finite(values: Any, fallback: float) -> list[float]:
    return [float(v) if math.isfinite(float(v)) else fallback for v in np.ravel(values)]


def multi_controller_constants(ctrl: Any) -> dict[str, Any]:
    """The numbers of an ``m``-input controller's law (JSON-ready floats and lists).

    ``K (m, n)``, ``K_i (m, m)``, ``outputs (m,)``, ``v_eq (m,)``, ``u_bounds`` as
    ``[lo (m), hi (m)]``, ``u_min``/``u_max (m,)``; infinite bounds become +-3.4e38.
    """
    region = ctrl.region
    lo, hi = ctrl.u_bounds
    return {
        "n": int(ctrl.n),
        "m": int(ctrl.m),
        "dt": float(ctrl.dt),
        "K": np.asarray(ctrl.K, dtype=np.float64).tolist(),
        "K_i": np.asarray(ctrl.K_i, dtype=np.float64).tolist(),
        "integral": bool(ctrl.integral),
        "outputs": [int(i) for i in ctrl.outputs],
        "x_eq": [float(v) for v in ctrl.x_eq],
        "z_eq": [float(v) for v in ctrl.z_eq],
        "v_eq": [float(v) for v in np.ravel(ctrl.v_eq)],
        "u_bounds": [_finite(lo, -_BIG), _finite(hi, _BIG)],
        "x_min": _finite(region.x_min, -_BIG),
        "x_max": _finite(region.x_max, _BIG),
        "u_min": _finite(region.u_min, -_BIG),
        "u_max": _finite(region.u_max, _BIG),
    }


def _selector(m: int, rows: np.ndarray, cols: np.ndarray) -> Tensor:
    """``(len(rows), m * m)`` one-hot: raw entry ``j`` goes to ``(rows[j], cols[j])``."""
    sel = np.zeros((len(rows), m * m))
    sel[np.arange(len(rows)), rows * m + cols] = 1.0
    return torch.as_tensor(sel)


class GainGraph(nn.Module):
    """``x (B, n) -> (alpha (B, m), beta (B, m, m))`` of an FLNet with ``m >= 2`` inputs,
    the model's own map (``beta = diag(std_u) P L D U``) in exportable operations."""

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model
        m, dtype = int(model.m), model.A.dtype
        self.m, self.k = m, m * (m - 1) // 2
        self.eps1 = float(model.config.eps1)
        self.gamma_form = model.config.input_form == "gamma-beta"
        perm = model.gain.permutation
        self.perm = None if perm is None else [int(p) for p in perm]
        # Row-major strict lower and upper positions, the layout of InvertibleGain's raw.
        self.register_buffer("sel_lower", _selector(m, *np.tril_indices(m, -1)).to(dtype))
        self.register_buffer("sel_upper", _selector(m, *np.triu_indices(m, 1)).to(dtype))
        self.register_buffer("eye", torch.eye(m, dtype=dtype).reshape(1, m * m))

    def normalised(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised ``a (B, m)`` and ``P L D U (B, m, m)``."""
        model, m, k = self.model, self.m, self.k
        x_tilde = model.x_norm(x)
        a = model.alpha_net(x_tilde)
        raw = model.beta_net(x_tilde)
        d = raw[:, :m]
        floor = torch.full_like(d, self.eps1)
        d = torch.where(d.abs() >= self.eps1, d, torch.where(d >= 0, floor, -floor))
        lower = (self.eye + raw[:, m : m + k] @ self.sel_lower).reshape(-1, m, m)
        upper = (self.eye + raw[:, m + k :] @ self.sel_upper).reshape(-1, m, m)
        gain = (lower * d.unsqueeze(-2)) @ upper
        if self.perm is not None:
            gain = gain[:, self.perm, :]
        if self.gamma_form:
            u0 = -model.u_norm.mean / model.u_norm.std
            a = u0 - (gain @ a.unsqueeze(-1)).squeeze(-1)
        return a, gain

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        a, gain = self.normalised(x)
        norm = self.model.u_norm
        return norm.inverse(a), norm.std[:, None] * gain


class MultiControllerGraph(nn.Module):
    """An ``m``-input linearizing controller's regulation law as a stateless module (see the
    module doc).

    ``forward(x (B, n), q (B, m))`` returns ``(u (B, m), q_next (B, m), x_outside (B, n),
    u_outside (B, m), saturated (B, m))``, the flags as 0/1, all in the model's dtype.
    """

    def __init__(self, ctrl: Any) -> None:
        super().__init__()
        self.model = ctrl.model
        self.gains = GainGraph(ctrl.model)
        c = multi_controller_constants(ctrl)
        self.constants = c
        dtype = ctrl.model.A.dtype

        def buffer(name: str, value: Any) -> None:
            self.register_buffer(name, torch.as_tensor(value, dtype=dtype))

        for name in ("K", "K_i", "z_eq", "v_eq", "x_min", "x_max", "u_min", "u_max"):
            buffer(name, c[name])
        buffer("lo", c["u_bounds"][0])
        buffer("hi", c["u_bounds"][1])
        buffer("safe", safe_input(*c["u_bounds"]))
        buffer("y_eq", [c["x_eq"][i] for i in c["outputs"]])
        self.register_buffer("outputs", torch.as_tensor(c["outputs"], dtype=torch.long))
        self.dt, self.integral = c["dt"], c["integral"]

    def forward(self, x: Tensor, q: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        q = q.to(self.K_i.dtype)  # a float64 integrator from the caller, as one input allows
        z = self.model.phi(x)
        v = self.v_eq + (z - self.z_eq) @ self.K.T + q @ self.K_i.T
        alpha, beta = self.gains(x)
        u_raw = alpha + (beta @ v.unsqueeze(-1)).squeeze(-1)
        u = torch.minimum(torch.maximum(u_raw, self.lo), self.hi)
        err = x.index_select(1, self.outputs) - self.y_eq
        if self.integral:
            push = (beta @ self.K_i) * err.unsqueeze(1)  # (B, inputs, integrators)
            over = (u_raw > self.hi).unsqueeze(-1) & (push > 0)
            under = (u_raw < self.lo).unsqueeze(-1) & (push < 0)
            wind = (over | under).any(dim=1)
            q_next = q + torch.where(wind, torch.zeros_like(err), self.dt * err)
        else:
            q_next = q * 0.0
        bad = faulty_rows(x, q, u_raw).unsqueeze(1)  # the rule of ControllerGraph
        u = torch.where(bad, self.safe.expand_as(u), u)
        kept = torch.where(torch.isfinite(q), q, torch.zeros_like(q))
        q_next = torch.where(bad, kept, q_next)
        x_outside = (~((x >= self.x_min) & (x <= self.x_max))).to(x.dtype)
        u_outside = ((u_raw < self.u_min) | (u_raw > self.u_max) | bad).to(x.dtype)
        saturated = ((u != u_raw) | bad).to(x.dtype)
        return u, q_next, x_outside, u_outside, saturated
