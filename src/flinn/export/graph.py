"""The deployed controller as one pure function: ``(x, q) -> (u, q_next, flags)``.

:class:`ControllerGraph` freezes a linearizing controller of a model with ``m`` inputs
(:class:`~flinn.feedback.LinearizingController`, one class for every ``m``) in regulation mode
(target ``x_eq``) into a plain ``nn.Module`` whose only state is passed in and out, so that
ONNX, TorchScript, the numpy evaluator and the C file run exactly the same law::

    z      = phi(x)                                                  (B, n)
    v      = v_eq + (z - z_eq) K^T + q K_i^T                         (B, m), K (m, n), K_i (m, m)
    u_raw  = alpha(x) + beta(x) v                                    (B, m), beta (B, m, m)
    u      = min(max(u_raw, lo), hi)                                 per input
    q_next = q + dt (x[:, outputs] - x_eq[outputs])                  one integrator per output

except that integrator ``i`` keeps its value at a sample where its increment would push
some clipped input further beyond its limit: ``push[b, j, i] = (beta K_i)[b, j, i] err[b, i]``
with ``u_raw[b, j] > hi[j]`` and ``push > 0`` (or ``< lo[j]`` and ``< 0``). One input is the
case ``m = 1``: ``K_i = [[k_i]]``, one output. Without integral action ``q_next`` is zero.

Flags per loop: ``x_outside (B, n)`` (the state components outside the training box),
``u_outside`` (``u_raw`` left each input's training range) and ``saturated`` (``u`` was
clipped), as 0/1 in the model's dtype.

**A faulty sample** is one where ``x``, ``q`` or ``u_raw`` has a component that float32
cannot hold: a NaN, an infinity (a dropped sensor), or a finite magnitude of 2^128 - 2^103
(~3.4e38) or more, which float32 rounds to infinity. One rule for every format, whatever its
float type: a float32 graph cannot tell 1e39 from infinity, and where its law overflows
(``beta v`` grows as ``|x|^2``: about ``|x| > 1e19`` for a small model) it gets an infinite
or NaN ``u_raw``, which a float64 evaluation sees as a magnitude float32 cannot hold. Such a
sample gets the safe input :func:`~flinn.export.numpy_runtime.safe_input`
``clip(0, lo, hi)``, keeps ``q`` (a component float32 cannot hold becomes 0, so that one bad
sample does not poison the integrator), and raises every flag but the in-range, in-box
states' ``x_outside``. (Formats can still differ where the float32 law overflows in a sum
whose float64 value is in range, or within rounding of the limit.)

Shapes at the door: ``q``, ``u``, ``q_next``, ``u_outside`` and ``saturated`` are ``(B, m)``,
and ``(B,)`` for one input, as one-input exports have always been.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from ..models.input_gain import signed_floor
from .numpy_runtime import FLOAT32_OVERFLOW, chain_constants, safe_input

__all__ = ["ControllerGraph", "GainGraph", "controller_constants", "faulty_rows"]

#: The ONNX/TorchScript signature, in order.
INPUTS = ("x", "q")
OUTPUTS = ("u", "q_next", "x_outside", "u_outside", "saturated")
_BIG = 3.4e38  # float32's range: an infinite bound that no finite input reaches


def _finite(values: Any, fallback: float) -> list[float]:
    return [float(v) if math.isfinite(float(v)) else fallback for v in np.ravel(values)]


def controller_constants(ctrl: Any) -> dict[str, Any]:
    """The numbers of a controller's law as the numpy export stores them (JSON-ready).

    ``m >= 2`` inputs (version 2): ``K (m, n)``, ``K_i (m, m)``, ``outputs (m,)``,
    ``v_eq (m,)``, ``u_bounds`` as ``[lo (m), hi (m)]``, ``u_min``/``u_max (m,)``. One input
    (version 1, the layout one-input files have always had): ``K (n,)``, ``k_i``, ``output``,
    ``v_eq``, ``u_bounds = [lo, hi]``, ``u_min``, ``u_max`` as numbers. Infinite bounds
    become +-3.4e38, which no finite input reaches. Read through the controller's public
    attributes only.
    """
    n, m = int(ctrl.n), int(ctrl.model.m)
    region = ctrl.region
    lo, hi = ctrl.u_bounds
    k_i = np.asarray(getattr(ctrl, "K_i", getattr(ctrl, "k_i", 0.0)), dtype=np.float64)
    outputs = getattr(ctrl, "outputs", None)
    c = {
        "n": n,
        "m": m,
        "dt": float(ctrl.dt),
        "K": np.asarray(ctrl.K, dtype=np.float64).reshape(m, n).tolist(),
        "K_i": k_i.reshape(m, m).tolist(),
        "integral": bool(ctrl.integral),
        "outputs": [int(i) for i in (outputs if outputs is not None else [ctrl.output])],
        "x_eq": [float(v) for v in ctrl.x_eq],
        "z_eq": [float(v) for v in ctrl.z_eq],
        "v_eq": [float(v) for v in np.ravel(ctrl.v_eq)],
        "u_bounds": [_finite(lo, -_BIG), _finite(hi, _BIG)],
        "x_min": _finite(region.x_min, -_BIG),
        "x_max": _finite(region.x_max, _BIG),
        "u_min": _finite(region.u_min, -_BIG),
        "u_max": _finite(region.u_max, _BIG),
    }
    return c if m > 1 else _one_input_layout(c)


def _one_input_layout(c: dict[str, Any]) -> dict[str, Any]:
    """The version-1 constants of a one-input law (``m`` dropped, each ``(1,)`` a number)."""
    (lo,), (hi,) = c["u_bounds"]
    one = {k: v for k, v in c.items() if k not in ("m", "K_i", "outputs")}
    one.update(K=c["K"][0], v_eq=c["v_eq"][0], u_bounds=[lo, hi])
    one.update(u_min=c["u_min"][0], u_max=c["u_max"][0])
    one.update(k_i=c["K_i"][0][0], output=c["outputs"][0])
    order = ["n", "dt", "K", "k_i", "integral", "output", "x_eq", "z_eq", "v_eq", "u_bounds"]
    return {k: one[k] for k in [*order, "x_min", "x_max", "u_min", "u_max"]}


def faulty_rows(x: Tensor, q: Tensor, u_raw: Tensor, limit: Tensor) -> Tensor:
    """``(B,)``: the samples where ``x (B, n)``, ``q (B, m)`` or ``u_raw (B, m)`` has a NaN
    or a component of magnitude ``limit`` or more. ``limit`` is
    :data:`~flinn.export.numpy_runtime.FLOAT32_OVERFLOW` in the graph's dtype (infinity in
    float32)."""
    fits = [(t.abs() < limit).all(dim=1) for t in (x, q, u_raw)]
    return ~(fits[0] & fits[1] & fits[2])


def _selector(m: int, rows: np.ndarray, cols: np.ndarray) -> Tensor:
    """``(len(rows), m * m)`` one-hot: raw entry ``j`` goes to ``(rows[j], cols[j])``."""
    sel = np.zeros((len(rows), m * m))
    sel[np.arange(len(rows)), rows * m + cols] = 1.0
    return torch.as_tensor(sel)


class GainGraph(nn.Module):
    """``x (B, n) -> (alpha (B, m), beta (B, m, m))`` of an FLNet, the model's own map
    (``beta = diag(std_u) P L D U``; one input: ``std_u`` times the floored gain) in
    exportable operations.

    The model's :class:`~flinn.models.input_gain.InvertibleGain` fills ``L`` and ``U`` by
    indexed assignment, which the ONNX exporter turns into an invalid graph; here they are
    matrix products. A model with a prior (one input) is the model's own
    :meth:`~flinn.models.FLNet.alpha_beta` (the prior's gains plus the corrections).
    """

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model
        m, dtype = int(model.m), model.A.dtype
        self.m, self.k = m, m * (m - 1) // 2
        self.eps1 = float(model.config.eps1)
        self.gamma_form = model.config.input_form == "gamma-beta"
        self.prior = bool(getattr(model, "has_prior", False))
        perm = getattr(getattr(model, "gain", None), "permutation", None)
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
        d = signed_floor(raw[:, :m], self.eps1)
        if k == 0:  # one input: L = U = 1
            gain = d.unsqueeze(-1)
        else:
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
        if self.prior:
            alpha, beta = self.model.alpha_beta(x)
            return alpha[:, None], beta[:, None, None]
        a, gain = self.normalised(x)
        norm = self.model.u_norm
        return norm.inverse(a), norm.std[:, None] * gain


class ControllerGraph(nn.Module):
    """A linearizing controller's regulation law as a stateless module (see the module doc).

    ``forward(x (B, n), q (B, m))`` returns ``(u (B, m), q_next (B, m), x_outside (B, n),
    u_outside (B, m), saturated (B, m))``, the flags as 0/1, all in the model's dtype; for a
    one-input model ``q``, ``u``, ``q_next``, ``u_outside``, ``saturated`` are ``(B,)``.
    """

    def __init__(self, ctrl: Any) -> None:
        super().__init__()
        self.model = ctrl.model
        self.gains = GainGraph(ctrl.model)
        self.constants = controller_constants(ctrl)
        c = chain_constants(self.constants)
        dtype = ctrl.model.A.dtype

        def buffer(name: str, value: Any) -> None:
            self.register_buffer(name, torch.as_tensor(np.asarray(value), dtype=dtype))

        for name in ("K", "K_i", "z_eq", "v_eq", "x_min", "x_max", "u_min", "u_max", "lo", "hi"):
            buffer(name, c[name])
        buffer("safe", safe_input(c["lo"], c["hi"]))
        buffer("y_eq", c["y_eq"])
        buffer("limit", FLOAT32_OVERFLOW)  # infinity in float32
        self.register_buffer("outputs", torch.as_tensor(c["outputs"], dtype=torch.long))
        self.dt, self.integral, self.m = c["dt"], c["integral"], c["m"]

    def forward(self, x: Tensor, q: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        q = q.to(self.K_i.dtype)  # a float64 integrator from the caller
        if self.m == 1:
            q = q.unsqueeze(1)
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
        bad = faulty_rows(x, q, u_raw, self.limit).unsqueeze(1)
        u = torch.where(bad, self.safe.expand_as(u), u)
        kept = torch.where(q.abs() < self.limit, q, torch.zeros_like(q))
        q_next = torch.where(bad, kept, q_next)
        x_outside = (~((x >= self.x_min) & (x <= self.x_max))).to(x.dtype)
        u_outside = ((u_raw < self.u_min) | (u_raw > self.u_max) | bad).to(x.dtype)
        saturated = ((u != u_raw) | bad).to(x.dtype)
        if self.m == 1:  # one input: (B,) at the door
            return u[:, 0], q_next[:, 0], x_outside, u_outside[:, 0], saturated[:, 0]
        return u, q_next, x_outside, u_outside, saturated
