"""A pure-numpy evaluator of an exported model and controller (no torch, no onnxruntime).

:func:`flinn.export.export_numpy` writes one ``.npz``: the model's weights (float64) under
their state-dict names, and a JSON header ``__meta__`` with the architecture, ``A``, ``B``
and the controller's constants. :class:`NumpyController` reads it back
(``allow_pickle=False``) and runs the same law as :class:`~flinn.export.graph.ControllerGraph`
(one input: ``q``, ``u`` ``(B,)``) or, for ``m >= 2`` inputs,
:class:`~flinn.export.graph_multi.MultiControllerGraph` (``q``, ``u``, ``u_outside``,
``saturated`` ``(B, m)``; ``beta (B, m, m)`` is the model's
:class:`~flinn.models.input_gain.InvertibleGain` ``diag(std_u) P L D U``).
This module imports only numpy and the standard library, so it can be copied to a target.

The header of a single-input file is version 1 (as before there were several inputs); a
multi-input file is version 2 and adds ``m``, ``indices`` (the controllability indices),
``gain_permutation`` (None: the identity) and, in the controller's constants, ``outputs``
(the state index of each integrated output), ``K (m, n)`` and ``K_i (m, m)``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["NumpyController", "NumpyModel", "safe_input"]

FORMAT = "flinn-numpy-export"
#: The header version of a single-input export.
VERSION = 1
#: The header version of an export with ``m >= 2`` inputs.
VERSION_MULTI = 2


def safe_input(lo: Any, hi: Any) -> np.ndarray:
    """The input a faulty sample (a NaN or infinite state, a dropped sensor) gets in every
    export format: 0 clipped to ``[lo, hi]``, per input."""
    return np.minimum(np.maximum(0.0, np.asarray(lo, dtype=np.float64)), hi)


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

    Shapes as the torch model's: states ``(B, n)``; one input: ``alpha``, ``beta`` ``(B,)``,
    ``B (n, 1)``; ``m >= 2`` inputs: ``alpha (B, m)``, ``beta (B, m, m)``, ``B (n, m)``.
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
        if self.m > 1:
            self.u_mean, self.u_std = w["u_norm.mean"], w["u_norm.std"]
            perm = meta.get("gain_permutation")
            self.permutation = None if perm is None else [int(p) for p in perm]
        else:
            self.u_mean, self.u_std = float(w["u_norm.mean"][0]), float(w["u_norm.std"][0])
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

    def _gains(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x_tilde = (np.asarray(x, np.float64) - self.x_mean) / self.x_std
        if self.m > 1:
            return self._gains_multi(x_tilde)
        a = self.alpha_net(x_tilde)[..., 0]
        b = self.beta_net(x_tilde)[..., 0]
        b = np.where(np.abs(b) >= self.eps1, b, np.where(b >= 0, self.eps1, -self.eps1))
        if self.gamma_form:
            a = -self.u_mean / self.u_std - a * b
        return a, b

    def _gains_multi(self, x_tilde: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ``a (..., m)`` and ``P L D U (..., m, m)`` (InvertibleGain's layout:
        ``raw[:m]`` the diagonal, then strict L, then strict U, each row-major)."""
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

    def alpha(self, x: np.ndarray) -> np.ndarray:
        """``alpha(x)`` in input units, ``(B, n) -> (B,)`` (``(B, m)`` for m inputs)."""
        return self._gains(x)[0] * self.u_std + self.u_mean

    def beta(self, x: np.ndarray) -> np.ndarray:
        """``beta(x)`` in input units per unit v, ``(B, n) -> (B,)`` (``(B, m, m)``,
        ``diag(std_u) P L D U``, for m inputs)."""
        if self.m > 1:
            return self.u_std[:, None] * self._gains(x)[1]
        return self._gains(x)[1] * self.u_std

    def alpha_beta(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(alpha(x), beta(x))`` from one pass of the networks, shapes as above."""
        a, b = self._gains(x)
        if self.m > 1:
            return a * self.u_std + self.u_mean, self.u_std[:, None] * b
        return a * self.u_std + self.u_mean, b * self.u_std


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

    ``step`` is the pure function of :class:`~flinn.export.graph.ControllerGraph` (one
    input) or :class:`~flinn.export.graph_multi.MultiControllerGraph` (:attr:`m` >= 2
    inputs: ``q``, ``u``, ``u_outside``, ``saturated`` are ``(B, m)``); ``__call__(x)``
    keeps the integrator ``q`` itself (``reset(batch)`` clears it), like
    :class:`~flinn.feedback.LinearizingController`. ``x``: float64 ``(B, n)``, sampled every
    :attr:`dt` seconds, ``u`` held in between.
    """

    def __init__(self, model: NumpyModel, constants: dict[str, Any]) -> None:
        self.model, self.c = model, constants
        self.dt, self.n = float(constants["dt"]), int(constants["n"])
        self.m = int(constants.get("m", 1))
        self.K, self.z_eq = np.asarray(constants["K"]), np.asarray(constants["z_eq"])
        self.x_min, self.x_max = np.asarray(constants["x_min"]), np.asarray(constants["x_max"])
        self.lo, self.hi = constants["u_bounds"]
        if self.m > 1:
            self.lo, self.hi = np.asarray(self.lo), np.asarray(self.hi)
            self.K_i, self.v_eq = np.asarray(constants["K_i"]), np.asarray(constants["v_eq"])
            self.outputs = [int(i) for i in constants["outputs"]]
            self.y_eq = np.asarray(constants["x_eq"])[self.outputs]
            self.u_min, self.u_max = np.asarray(constants["u_min"]), np.asarray(constants["u_max"])
        self._q: np.ndarray | None = None

    @classmethod
    def load(cls, path: str | Path) -> NumpyController:
        """Read an export written by :func:`flinn.export.export_numpy`."""
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["__meta__"]))
            if meta.get("format") != FORMAT or meta.get("version") not in (VERSION, VERSION_MULTI):
                raise ValueError(
                    f"{path} is not a flinn numpy export (version {VERSION} or {VERSION_MULTI})"
                )
            weights = {k: data[k].astype(np.float64) for k in data.files if k != "__meta__"}
        return cls(NumpyModel(weights, meta), meta["controller"])

    def step(self, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(u, q_next, x_outside, u_outside, saturated)`` for ``x`` ``(B, n)``, ``q`` ``(B,)``
        (``(B, m)`` for m inputs, and then ``u``, ``q_next``, ``u_outside``, ``saturated``)."""
        x, q = self._checked(x, q)
        with np.errstate(invalid="ignore", over="ignore"):  # a faulty sample's NaN and inf
            return self._step_multi(x, q) if self.m > 1 else self._step_one(x, q)

    def _step_one(self, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """The one-input law of :class:`~flinn.export.graph.ControllerGraph`."""
        c, m = self.c, self.model
        v = c["v_eq"] + (m.phi(x) - self.z_eq) @ self.K + c["k_i"] * q
        beta = m.beta(x)
        u_raw = m.alpha(x) + beta * v
        u = np.clip(u_raw, self.lo, self.hi)
        err = x[:, c["output"]] - c["x_eq"][c["output"]]
        if c["integral"]:
            push = beta * c["k_i"] * err
            wind = ((u_raw > self.hi) & (push > 0)) | ((u_raw < self.lo) & (push < 0))
            q_next = q + np.where(wind, 0.0, self.dt * err)
        else:
            q_next = np.zeros_like(q)
        return self._fault_rule(x, q, u, u_raw, q_next, c["u_min"], c["u_max"])

    def _step_multi(self, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """The ``m``-input law of :class:`~flinn.export.graph_multi.MultiControllerGraph`."""
        model = self.model
        v = self.v_eq + (model.phi(x) - self.z_eq) @ self.K.T + q @ self.K_i.T
        alpha, beta = model.alpha_beta(x)
        u_raw = alpha + (beta @ v[..., None])[..., 0]
        u = np.minimum(np.maximum(u_raw, self.lo), self.hi)
        err = x[:, self.outputs] - self.y_eq
        if self.c["integral"]:
            # Integrator i is frozen where its increment pushes a clipped input further out.
            push = (beta @ self.K_i) * err[:, None, :]  # (B, inputs, integrators)
            over = (u_raw > self.hi)[:, :, None] & (push > 0)
            under = (u_raw < self.lo)[:, :, None] & (push < 0)
            q_next = q + np.where((over | under).any(axis=1), 0.0, self.dt * err)
        else:
            q_next = np.zeros_like(q)
        return self._fault_rule(x, q, u, u_raw, q_next, self.u_min, self.u_max)

    def _checked(self, x: Any, q: Any) -> tuple[np.ndarray, np.ndarray]:
        """``x`` ``(B, n)`` and ``q`` ``(B,)`` (``(B, m)``) as float64; ValueError otherwise."""
        x, q = np.asarray(x, dtype=np.float64), np.asarray(q, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n:
            raise ValueError(f"x must be a (batch, {self.n}) array, got shape {x.shape}")
        if q.shape != self._q_shape(x.shape[0]):
            raise ValueError(f"q must have shape {self._q_shape(x.shape[0])}, got {q.shape}")
        return x, q

    def _fault_rule(
        self,
        x: np.ndarray,
        q: np.ndarray,
        u: np.ndarray,
        u_raw: np.ndarray,
        q_next: np.ndarray,
        u_min: Any,
        u_max: Any,
    ) -> tuple[np.ndarray, ...]:
        """The flags, and the rule of :class:`~flinn.export.graph.ControllerGraph` for a
        sample with a non-finite ``x`` or ``q`` or a NaN ``u_raw``: the safe input
        ``clip(0, lo, hi)``, ``q`` kept (0 where it is not finite), every flag raised."""
        finite = np.isfinite(x).all(axis=1) & np.isfinite(q.reshape(len(x), -1)).all(axis=1)
        bad = ~finite | np.isnan(u_raw.reshape(len(x), -1)).any(axis=1)
        bad_b = bad if q.ndim == 1 else bad[:, None]
        u = np.where(bad_b, safe_input(self.lo, self.hi), u)
        q_next = np.where(bad_b, np.where(np.isfinite(q), q, 0.0), q_next)
        x_outside = ~((x >= self.x_min) & (x <= self.x_max))
        u_outside = (u_raw < u_min) | (u_raw > u_max) | bad_b
        return u, q_next, x_outside, u_outside, (u != u_raw) | bad_b

    def reset(self, batch: int | None = None) -> None:
        """Clear the integrator for ``batch`` parallel loops (None: sized at the next call)."""
        self._q = None if batch is None else np.zeros(self._q_shape(batch))

    def _q_shape(self, batch: int) -> tuple[int, ...]:
        return (batch,) if self.m == 1 else (batch, self.m)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The input ``(B,)`` (``(B, m)``) to hold over the next period; advances the
        integrator."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n or not np.isfinite(x).all():
            raise ValueError(f"x must be a finite (batch, {self.n}) array, got {x.shape}")
        if self._q is None or self._q.shape[0] != x.shape[0]:
            self._q = np.zeros(self._q_shape(x.shape[0]))
        u, self._q, *_ = self.step(x, self._q)
        return u
