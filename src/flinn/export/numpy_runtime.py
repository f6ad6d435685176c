"""A pure-numpy evaluator of an exported model and controller (no torch, no onnxruntime).

:func:`flinn.export.export_numpy` writes one ``.npz``: the model's weights (float64) under
their state-dict names, and a JSON header ``__meta__`` with the architecture, ``A``, ``B``
and the controller's constants. :class:`NumpyController` reads it back
(``allow_pickle=False``) and runs the same law as :class:`~flinn.export.graph.ControllerGraph`.
This module imports only numpy and the standard library, so it can be copied to a target.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["NumpyController", "NumpyModel"]

FORMAT = "flinn-numpy-export"
VERSION = 1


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


class NumpyModel:
    """phi, phi_inverse, alpha, beta and (A, B) of an exported model, in float64 numpy.

    Shapes as the torch model's: states ``(B, n)``, inputs ``(B,)``.
    """

    def __init__(self, weights: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        cfg = meta["model_config"]
        self.n, self.dt = int(meta["n"]), float(meta["dt"])
        self.A, self.B = np.asarray(meta["A"]), np.asarray(meta["B"])
        self.eps1, self.s_bound = float(cfg["eps1"]), float(cfg["s_bound"])
        self.gamma_form = cfg["input_form"] == "gamma-beta"
        w = weights
        self.x_mean, self.x_std = w["x_norm.mean"], w["x_norm.std"]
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
        a = self.alpha_net(x_tilde)[..., 0]
        b = self.beta_net(x_tilde)[..., 0]
        b = np.where(np.abs(b) >= self.eps1, b, np.where(b >= 0, self.eps1, -self.eps1))
        if self.gamma_form:
            a = -self.u_mean / self.u_std - a * b
        return a, b

    def alpha(self, x: np.ndarray) -> np.ndarray:
        """``alpha(x)`` in input units, ``(B, n) -> (B,)``."""
        return self._gains(x)[0] * self.u_std + self.u_mean

    def beta(self, x: np.ndarray) -> np.ndarray:
        """``beta(x)`` in input units per unit v, ``(B, n) -> (B,)``."""
        return self._gains(x)[1] * self.u_std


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

    ``step`` is the pure function of :class:`~flinn.export.graph.ControllerGraph`;
    ``__call__(x)`` keeps the integrator ``q`` itself (``reset(batch)`` clears it), like
    :class:`~flinn.feedback.LinearizingController`. ``x``: float64 ``(B, n)``, sampled every
    :attr:`dt` seconds, ``u`` held in between.
    """

    def __init__(self, model: NumpyModel, constants: dict[str, Any]) -> None:
        self.model, self.c = model, constants
        self.dt, self.n = float(constants["dt"]), int(constants["n"])
        self.K, self.z_eq = np.asarray(constants["K"]), np.asarray(constants["z_eq"])
        self.x_min, self.x_max = np.asarray(constants["x_min"]), np.asarray(constants["x_max"])
        self.lo, self.hi = constants["u_bounds"]
        self._q: np.ndarray | None = None

    @classmethod
    def load(cls, path: str | Path) -> NumpyController:
        """Read an export written by :func:`flinn.export.export_numpy`."""
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["__meta__"]))
            if meta.get("format") != FORMAT or meta.get("version") != VERSION:
                raise ValueError(f"{path} is not a flinn numpy export (version {VERSION})")
            weights = {k: data[k].astype(np.float64) for k in data.files if k != "__meta__"}
        return cls(NumpyModel(weights, meta), meta["controller"])

    def step(self, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(u, q_next, x_outside, u_outside, saturated)`` for ``x`` ``(B, n)``, ``q`` ``(B,)``."""
        c, m = self.c, self.model
        x = np.asarray(x, dtype=np.float64)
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
        x_outside = (x < self.x_min) | (x > self.x_max)
        u_outside = (u_raw < c["u_min"]) | (u_raw > c["u_max"])
        return u, q_next, x_outside, u_outside, u != u_raw

    def reset(self, batch: int | None = None) -> None:
        """Clear the integrator for ``batch`` parallel loops (None: sized at the next call)."""
        self._q = None if batch is None else np.zeros(batch)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The input ``(B,)`` to hold over the next period; advances the integrator."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n or not np.isfinite(x).all():
            raise ValueError(f"x must be a finite (batch, {self.n}) array, got {x.shape}")
        if self._q is None or self._q.shape[0] != x.shape[0]:
            self._q = np.zeros(x.shape[0])
        u, self._q, *_ = self.step(x, self._q)
        return u
