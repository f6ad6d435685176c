"""A pure-numpy evaluator of an exported model and controller (no torch, no onnxruntime).

:func:`flinn.export.export_controller` (format ``numpy``) writes one ``.npz``: the model's
weights (float64) under their state-dict names, and a JSON header ``__meta__`` with the
architecture, ``A``, ``B`` and the controller's constants. :class:`NumpyController` reads it
back (``allow_pickle=False``) and runs the law of :class:`~flinn.export.graph.ControllerGraph`
for ``m`` inputs (``q``, ``u``, ``u_outside``, ``saturated`` ``(B, m)``, and ``(B,)`` for one
input; ``beta (B, m, m)`` is the model's :class:`~flinn.models.input_gain.InvertibleGain`
``diag(std_u) P L D U``). This module imports only numpy and the standard library, so it can
be copied to a target.

The header of a single-input file is version 1 (as before there were several inputs): its
controller's ``K`` is ``(n,)`` and ``k_i``, ``output``, ``v_eq``, the bounds are numbers. A
multi-input file is version 2 and adds ``m``, ``indices`` (the controllability indices),
``gain_permutation`` (None: the identity) and, in the controller's constants, ``outputs``
(the state index of each integrated output), ``K (m, n)`` and ``K_i (m, m)``. Both are read
into the one ``m``-input form (:func:`chain_constants`) on entry.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FLOAT32_OVERFLOW", "NumpyController", "NumpyModel", "chain_constants", "safe_input"]

FORMAT = "flinn-numpy-export"
#: The header version of a single-input export.
VERSION = 1
#: The header version of an export with ``m >= 2`` inputs.
VERSION_MULTI = 2
#: 2^128 - 2^103: the smallest magnitude float32 rounds to infinity. A component of ``x``,
#: ``q`` or ``u_raw`` this large (or NaN) makes a sample faulty in every export format.
FLOAT32_OVERFLOW = 2.0**128 - 2.0**103


def safe_input(lo: Any, hi: Any) -> np.ndarray:
    """The input a faulty sample (a NaN, infinite or float32-overflowing state, a dropped
    sensor) gets in every export format: 0 clipped to ``[lo, hi]``, per input."""
    return np.minimum(np.maximum(0.0, np.asarray(lo, dtype=np.float64)), hi)


def chain_constants(c: dict[str, Any]) -> dict[str, Any]:
    """A controller's stored constants (version 1 or 2) in the ``m``-input form, as arrays:
    ``K (m, n)``, ``K_i (m, m)``, ``outputs (m,)``, ``v_eq``, ``lo``, ``hi``, ``u_min``,
    ``u_max``, ``y_eq`` (the outputs' targets) ``(m,)``, plus ``n``, ``m``, ``dt``,
    ``integral``, ``x_eq``, ``z_eq``, ``x_min``, ``x_max``."""
    n = int(c["n"])
    if "m" in c:
        m, k_i, outputs = int(c["m"]), c["K_i"], c["outputs"]
    else:  # version 1: one input, one integrator
        m, k_i, outputs = 1, [[c["k_i"]]], [c["output"]]
    vector = {k: np.asarray(c[k], dtype=np.float64) for k in ("x_eq", "z_eq", "x_min", "x_max")}
    inputs = {k: np.asarray(c[k], dtype=np.float64).reshape(m) for k in ("v_eq", "u_min", "u_max")}
    lo, hi = (np.asarray(b, dtype=np.float64).reshape(m) for b in c["u_bounds"])
    out = [int(i) for i in outputs]
    return {
        **vector,
        **inputs,
        "n": n,
        "m": m,
        "dt": float(c["dt"]),
        "integral": bool(c["integral"]),
        "K": np.asarray(c["K"], dtype=np.float64).reshape(m, n),
        "K_i": np.asarray(k_i, dtype=np.float64).reshape(m, m),
        "outputs": out,
        "y_eq": vector["x_eq"][out],
        "lo": lo,
        "hi": hi,
    }


def _silu(a: np.ndarray) -> np.ndarray:
    return a / (1.0 + np.exp(-a))


class _MLP:
    """``Linear -> SiLU -> ... -> Linear`` from the weights under ``prefix.net.<k>``."""

    def __init__(self, weights: dict[str, np.ndarray], prefix: str) -> None:
        index = sorted(
            int(k[len(prefix) + 5 :].split(".")[0])
            for k in weights
            if k.startswith(prefix + ".net.") and k.endswith(".weight")
        )
        self.layers = [
            (weights[f"{prefix}.net.{i}.weight"].T.copy(), weights[f"{prefix}.net.{i}.bias"])
            for i in index
        ]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for k, (w, b) in enumerate(self.layers):
            x = x @ w + b
            if k < len(self.layers) - 1:
                x = _silu(x)
        return x


def _signed_floor(a: np.ndarray, eps: float) -> np.ndarray:
    """``sgn(a) max(|a|, eps)`` with ``sgn(0) = +1``."""
    return np.where(np.abs(a) >= eps, a, np.where(a >= 0, eps, -eps))


class NumpyModel:
    """phi, phi_inverse, alpha, beta and (A, B) of an exported model, in float64 numpy.

    Shapes as the torch model's: states ``(B, n)``; ``alpha (B, m)``, ``beta (B, m, m)``,
    ``B (n, m)``, and for one input ``alpha``, ``beta`` ``(B,)``, ``B (n, 1)``.
    """

    def __init__(self, weights: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        cfg = meta["model_config"]
        self.n, self.dt = int(meta["n"]), float(meta["dt"])
        self.m = int(meta.get("m", 1))
        self.indices = tuple(int(k) for k in meta.get("indices", [self.n]))
        self.A, self.B = np.asarray(meta["A"]), np.asarray(meta["B"])
        self.eps1, self.s_bound = float(cfg["eps1"]), float(cfg["s_bound"])
        self.gamma_form = cfg["input_form"] == "gamma-beta"
        w = weights
        self.x_mean, self.x_std = w["x_norm.mean"], w["x_norm.std"]
        #: ``(m,)``: the input normalisation.
        self.u_mean, self.u_std = w["u_norm.mean"].reshape(self.m), w["u_norm.std"].reshape(self.m)
        perm = meta.get("gain_permutation")
        self.permutation = None if perm is None else [int(p) for p in perm]
        self.alpha_net, self.beta_net = _MLP(w, "alpha_net"), _MLP(w, "beta_net")
        self.blocks = []
        for j in range(int(cfg["blocks"])):
            prefix = f"inn.blocks.{j}"
            if self.n == 1:
                self.blocks.append(("constants", w[f"{prefix}.constants"]))
            else:
                self.blocks.append(("nets", [_MLP(w, f"{prefix}.nets.{i}") for i in range(self.n)]))
        self.W, self.W_inv, self.bias = _linear_layer(w, self.n)

    def _scale_shift(self, block: tuple[str, Any], i: int, cols: list[np.ndarray]) -> tuple:
        kind, params = block
        if kind == "constants":
            raw = np.broadcast_to(params, (*cols[0].shape, 2))
        else:
            raw = params[i](np.stack(cols[:i] + cols[i + 1 :], axis=-1))
        s = self.s_bound * np.tanh(raw[..., 0] / self.s_bound)
        return s, raw[..., 1]

    def phi(self, x: np.ndarray) -> np.ndarray:
        """``z = phi(x)``, ``(B, n) -> (B, n)``."""
        cols = list(np.moveaxis((np.asarray(x, np.float64) - self.x_mean) / self.x_std, -1, 0))
        for block in self.blocks:
            for i in range(self.n):
                s, t = self._scale_shift(block, i, cols)
                cols[i] = cols[i] * np.exp(s) + t
        return np.stack(cols, axis=-1) @ self.W.T + self.bias

    def phi_inverse(self, z: np.ndarray) -> np.ndarray:
        """``x = phi^{-1}(z)``, ``(B, n) -> (B, n)``."""
        cols = list(np.moveaxis((np.asarray(z, np.float64) - self.bias) @ self.W_inv.T, -1, 0))
        for block in reversed(self.blocks):
            for i in reversed(range(self.n)):
                s, t = self._scale_shift(block, i, cols)
                cols[i] = (cols[i] - t) * np.exp(-s)
        return np.stack(cols, axis=-1) * self.x_std + self.x_mean

    def gains(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ``a (..., m)`` and ``P L D U (..., m, m)`` for states ``(..., n)``
        (InvertibleGain's layout: ``raw[:m]`` the diagonal, then strict L, then strict U,
        each row-major; one input: ``raw`` is the floored gain itself)."""
        x_tilde = (np.asarray(x, np.float64) - self.x_mean) / self.x_std
        m, k = self.m, self.m * (self.m - 1) // 2
        a = self.alpha_net(x_tilde)
        raw = self.beta_net(x_tilde)
        d = _signed_floor(raw[..., :m], self.eps1)
        lower = np.broadcast_to(np.eye(m), (*raw.shape[:-1], m, m)).copy()
        upper = lower.copy()
        rows, cols = np.tril_indices(m, -1)
        lower[..., rows, cols] = raw[..., m : m + k]
        rows, cols = np.triu_indices(m, 1)
        upper[..., rows, cols] = raw[..., m + k :]
        gain = (lower * d[..., None, :]) @ upper
        if self.permutation is not None:
            gain = gain[..., self.permutation, :]
        if self.gamma_form:
            a = -self.u_mean / self.u_std - (gain @ a[..., None])[..., 0]
        return a, gain

    def alpha_beta(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(alpha (B, m), beta (B, m, m))`` in input units, from one pass of the networks,
        whatever ``m``."""
        a, gain = self.gains(x)
        return a * self.u_std + self.u_mean, self.u_std[:, None] * gain

    def alpha(self, x: np.ndarray) -> np.ndarray:
        """``alpha(x)`` in input units, ``(B, n) -> (B, m)`` (``(B,)`` for one input)."""
        alpha = self.alpha_beta(x)[0]
        return alpha[..., 0] if self.m == 1 else alpha

    def beta(self, x: np.ndarray) -> np.ndarray:
        """``beta(x)`` in input units per unit v, ``(B, n) -> (B, m, m)``,
        ``diag(std_u) P L D U`` (``(B,)`` for one input)."""
        beta = self.alpha_beta(x)[1]
        return beta[..., 0, 0] if self.m == 1 else beta


def _linear_layer(w: dict[str, np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(W, W^-1, b)`` of phi's final ``W z + b`` layer, ``W = P L U``."""
    lower, upper = np.eye(n), np.diag(w["inn.linear.sign"] * np.exp(w["inn.linear.log_diag"]))
    rows, cols = np.tril_indices(n, -1)
    lower[rows, cols] = w["inn.linear.lower"]
    upper[cols, rows] = w["inn.linear.upper"]
    weight = w["inn.linear.permutation"] @ lower @ upper
    return weight, np.linalg.inv(weight), w["inn.linear.bias"]


class NumpyController:
    """The exported controller: ``u, q_next, flags = ctrl.step(x, q)`` in numpy.

    ``step`` is the pure function of :class:`~flinn.export.graph.ControllerGraph`:
    ``q``, ``u``, ``u_outside``, ``saturated`` are ``(B, m)``, ``(B,)`` for one input;
    ``__call__(x)`` keeps the integrator ``q`` itself (``reset(batch)`` clears it), like
    :class:`~flinn.feedback.LinearizingController`. ``x``: float64 ``(B, n)``, sampled every
    :attr:`dt` seconds, ``u`` held in between.
    """

    def __init__(self, model: NumpyModel, constants: dict[str, Any]) -> None:
        self.model, self.c = model, constants
        law = chain_constants(constants)
        self.law = law
        self.dt, self.n, self.m = law["dt"], law["n"], law["m"]
        self.K, self.K_i, self.z_eq, self.v_eq = law["K"], law["K_i"], law["z_eq"], law["v_eq"]
        self.x_min, self.x_max = law["x_min"], law["x_max"]
        self.u_min, self.u_max = law["u_min"], law["u_max"]
        self.outputs, self.y_eq = law["outputs"], law["y_eq"]
        self.lo, self.hi = law["lo"], law["hi"]
        if self.m == 1:  # one input: the bounds as numbers, as they always were
            self.lo, self.hi = float(self.lo[0]), float(self.hi[0])
        self._q: np.ndarray | None = None

    @classmethod
    def load(cls, path: str | Path) -> NumpyController:
        """Read an export written by :func:`flinn.export.export_controller` (version 1 or 2)."""
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["__meta__"]))
            if meta.get("format") != FORMAT or meta.get("version") not in (VERSION, VERSION_MULTI):
                raise ValueError(
                    f"{path} is not a flinn numpy export (version {VERSION} or {VERSION_MULTI})"
                )
            weights = {k: data[k].astype(np.float64) for k in data.files if k != "__meta__"}
        return cls(NumpyModel(weights, meta), meta["controller"])

    def step(self, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(u, q_next, x_outside, u_outside, saturated)`` for ``x`` ``(B, n)``, ``q``
        ``(B, m)`` (``(B,)`` for one input, and then ``u``, ``q_next``, ``u_outside``,
        ``saturated`` too)."""
        x, q = self._checked(x, q)
        with np.errstate(invalid="ignore", over="ignore"):  # a faulty sample's NaN and inf
            out = self._law(x, q.reshape(len(x), self.m))
        if self.m == 1:
            return tuple(o if k == 2 else o[:, 0] for k, o in enumerate(out))
        return out

    def _law(self, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """The law of :class:`~flinn.export.graph.ControllerGraph` on ``q (B, m)``."""
        model, law = self.model, self.law
        v = self.v_eq + (model.phi(x) - self.z_eq) @ self.K.T + q @ self.K_i.T
        alpha, beta = model.alpha_beta(x)
        u_raw = alpha + (beta @ v[..., None])[..., 0]
        u = np.minimum(np.maximum(u_raw, law["lo"]), law["hi"])
        err = x[:, self.outputs] - self.y_eq
        if law["integral"]:
            # Integrator i is frozen where its increment pushes a clipped input further out.
            push = (beta @ self.K_i) * err[:, None, :]  # (B, inputs, integrators)
            over = (u_raw > law["hi"])[:, :, None] & (push > 0)
            under = (u_raw < law["lo"])[:, :, None] & (push < 0)
            q_next = q + np.where((over | under).any(axis=1), 0.0, self.dt * err)
        else:
            q_next = np.zeros_like(q)
        # The fault rule: a NaN, or a component float32 cannot hold, in x, q or u_raw.
        fits_x, fits_q, fits_u = (np.abs(t) < FLOAT32_OVERFLOW for t in (x, q, u_raw))
        bad = ~(fits_x.all(axis=1) & fits_q.all(axis=1) & fits_u.all(axis=1))[:, None]
        u = np.where(bad, safe_input(law["lo"], law["hi"]), u)
        q_next = np.where(bad, np.where(fits_q, q, 0.0), q_next)
        x_outside = ~((x >= self.x_min) & (x <= self.x_max))
        u_outside = (u_raw < self.u_min) | (u_raw > self.u_max) | bad
        return u, q_next, x_outside, u_outside, (u != u_raw) | bad

    def _checked(self, x: Any, q: Any) -> tuple[np.ndarray, np.ndarray]:
        """``x`` ``(B, n)`` and ``q`` ``(B, m)`` (``(B,)``) as float64; ValueError otherwise."""
        x, q = np.asarray(x, dtype=np.float64), np.asarray(q, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n:
            raise ValueError(f"x must be a (batch, {self.n}) array, got shape {x.shape}")
        if q.shape != self._q_shape(x.shape[0]):
            raise ValueError(f"q must have shape {self._q_shape(x.shape[0])}, got {q.shape}")
        return x, q

    def reset(self, batch: int | None = None) -> None:
        """Clear the integrator for ``batch`` parallel loops (None: sized at the next call)."""
        self._q = None if batch is None else np.zeros(self._q_shape(batch))

    def _q_shape(self, batch: int) -> tuple[int, ...]:
        return (batch,) if self.m == 1 else (batch, self.m)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The input ``(B, m)`` (``(B,)``) to hold over the next period; advances the
        integrator. Refuses (ValueError) a state :meth:`step` would call faulty."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n or not (np.abs(x) < FLOAT32_OVERFLOW).all():
            raise ValueError(
                f"x must be a finite (batch, {self.n}) array within float32's range, "
                f"got shape {x.shape}"
            )
        if self._q is None or self._q.shape[0] != x.shape[0]:
            self._q = np.zeros(self._q_shape(x.shape[0]))
        u, self._q, *_ = self.step(x, self._q)
        return u
