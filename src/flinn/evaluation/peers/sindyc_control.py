"""The SINDYc model as a controller: ``sindyc-fl``, a data-only peer in the closed-loop benchmark.

SINDYc (:mod:`flinn.evaluation.peers.sindyc`) identifies ``x' = f(x) + G(x) u`` from the same
training data as flinn's model. Its library is control-affine by construction (the input
columns are ``poly_g(x) u_j``, no ``u^2`` or ``sin(u)`` terms), so ``f`` and ``G`` are read off
the coefficients. :class:`IdentifiedSystem` is that model as a
:class:`~flinn.systems.ControlAffineSystem` with ``m >= 1`` inputs, and
:func:`sindyc_fl_controller` gives it, unchanged, to
:class:`~flinn.feedback.AnalyticController`: the same Lie derivatives, decoupling matrix,
servo law, hold and saturation as the exact law built from the true model.

Two choices a control engineer makes when linearizing an identified model:

* **One library, no search.** :data:`CONTROL_LIBRARY` is SINDYc's cubic library with one
  Fourier frequency and the Fourier-monomial products: it holds every term of C1
  (``x2, x1^3, x1, x1 sin x2`` and ``u``); on C3 it lacks the Coulomb and Stribeck friction
  and the ``sgn(d) d^2`` spring term. With threshold 0 (plain ridge least squares) there is
  one fit and no validation rollouts (a search over SINDYc's 27 candidates took over 15
  minutes on C1's 30 trajectories). Another setting can be given.
* **The input acts where the data say it does.** A least-squares fit leaves tiny input
  coefficients in rows where the input has no direct effect (``x1'`` of C1). Tiny is not
  zero: the relative degree of the fitted model would drop to 1, and ``u = (v - L_f h) /
  L_g h`` would divide by noise. :func:`prune_inputs` removes input ``j`` from state row
  ``i`` where its share of that row, ``rms(G_ij(x) u_j) / rms(x_i')`` over the training
  samples, is below :data:`INPUT_SHARE`, and refits the row without those columns (STLSQ,
  same threshold).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ...data import Dataset
from ...errors import DataError
from ...feedback import AnalyticController
from ...systems import ControlAffineSystem
from .sindyc import AffineFeatures, SINDYc, require_pysindy
from .stlsq import compressed_stlsq

__all__ = [
    "CONTROL_LIBRARY",
    "INPUT_SHARE",
    "STRUCTURE_SHARE",
    "ControlFit",
    "IdentifiedSystem",
    "fit_control_model",
    "chain_structure",
    "column_states",
    "prune_inputs",
    "sindyc_fl_controller",
]

#: The SINDYc setting the controller peer fits (one candidate, see the module docstring).
CONTROL_LIBRARY: dict[str, Any] = {"degree": 3, "fourier": 1, "products": True, "threshold": 0.0}

#: An input whose terms explain less than this share (RMS ratio) of a state's derivative is
#: taken to have no direct effect on that state.
INPUT_SHARE = 0.01

#: With one input, the terms outside the strict-feedback chain leave a row when together they
#: explain less than this share (RMS ratio) of it.
STRUCTURE_SHARE = 0.05


class IdentifiedSystem(ControlAffineSystem):
    """``x' = Theta_f(x) xi_f + sum_j (Theta_g(x) xi_g,j) u_j``, a fitted SINDYc model.

    Args:
        features: the fitted library (:class:`~flinn.evaluation.peers.sindyc.AffineFeatures`).
        coefficients: ``(n, columns)`` in the library's column order (input columns ``i``
            outer, input ``j`` inner).
        inputs: m.
        box: ``(low, high)``, ``(n,)`` each: where the model was identified (the training
            states' range); the controller checks its relative degree on states drawn there.
        outputs: the state index of each output, one per input (``output_states``).
        names: state names, input names.
    """

    def __init__(
        self,
        features: AffineFeatures,
        coefficients: np.ndarray,
        inputs: int,
        box: tuple[Sequence[float], Sequence[float]],
        outputs: Sequence[int],
        names: Sequence[str],
        input_names: Sequence[str] | None = None,
    ) -> None:
        coef = np.asarray(coefficients, dtype=np.float64)
        self.features, self.coefficients = features, coef
        self._drift = torch.from_numpy(coef[:, : features.drift_size].T.copy())  # (p_f, n)
        gain = coef[:, features.drift_size :].T  # (p_g * m, n), rows (i outer, j inner)
        self._gain = torch.from_numpy(gain.reshape(-1, inputs, coef.shape[0]).copy())
        self.name = "sindyc-fl"  # type: ignore[misc]
        self.state_names = tuple(names)  # type: ignore[misc]
        self.state_units = ("",) * len(self.state_names)  # type: ignore[misc]
        self.input_names = (  # type: ignore[misc]
            tuple(input_names)
            if input_names is not None
            else tuple(f"u{j + 1}" for j in range(inputs))
        )
        self.input_units = ("",) * inputs  # type: ignore[misc]
        self.initial_box = (tuple(map(float, box[0])), tuple(map(float, box[1])))  # type: ignore[misc]
        self.output_states = tuple(int(i) for i in outputs)  # type: ignore[misc]

    def f(self, x: Tensor) -> Tensor:
        """Identified drift, ``(batch, n) -> (batch, n)``."""
        return self.features.drift(x) @ self._drift.to(x.dtype)

    def G(self, x: Tensor) -> Tensor:
        """Identified input fields as columns, ``(batch, n) -> (batch, n, m)``."""
        return torch.einsum("bi,ijn->bnj", self.features.gain(x), self._gain.to(x.dtype))

    def __repr__(self) -> str:
        return f"IdentifiedSystem(name='sindyc-fl', n={self.n}, m={self.m})"


@dataclass(frozen=True)
class ControlFit:
    """The identified model the controller peer linearizes, and how it was made.

    Attributes:
        system: the model (:class:`IdentifiedSystem`).
        hyperparameters: the SINDYc setting fitted.
        pruned: ``(state, input)`` pairs whose input terms were dropped (:func:`prune_inputs`).
        shares: ``(n, m)``, each input's RMS share of each state's derivative before pruning.
        seconds: the whole fit (pysindy's and the pruning refit), seconds.
        trajectories: training trajectories used.
        equations: pysindy's printed right-hand sides of the pruned model (``x0, x1, ...``
            for the states, ``u0, ...`` for the inputs).
    """

    system: IdentifiedSystem
    hyperparameters: dict[str, Any]
    pruned: list[tuple[int, int]]
    shares: np.ndarray
    seconds: float
    trajectories: int
    equations: list[str] = field(default_factory=list)

    def describe(self) -> dict[str, Any]:
        """JSON-ready record of the fit."""
        return {
            "hyperparameters": dict(self.hyperparameters),
            "input_pruned": [list(p) for p in self.pruned],
            "input_share": self.shares.tolist(),
            "fit_seconds": self.seconds,
            "trajectories": self.trajectories,
            "equations": list(self.equations),
        }


def fit_control_model(
    train: Dataset,
    hyperparameters: Mapping[str, Any] | None = None,
    outputs: Sequence[int] | None = None,
    input_share: float = INPUT_SHARE,
) -> ControlFit:
    """Fit SINDYc on ``train`` (one setting, default :data:`CONTROL_LIBRARY`) and prune its
    input field (:func:`prune_inputs`).

    Args:
        train: the training trajectories (continuous-time SINDYc, pysindy's finite
            differences).
        hyperparameters: the SINDYc setting (``degree``, ``fourier``, ``products``,
            ``threshold``, ``alpha``).
        outputs: the output states, one per input; default the first state for one input.
        input_share: see :data:`INPUT_SHARE`.

    Raises:
        MissingExtra: pysindy is not installed.
        DataError: ``outputs`` does not give one state per input.
    """
    require_pysindy()
    setting = dict(CONTROL_LIBRARY if hyperparameters is None else hyperparameters)
    outs = tuple(outputs) if outputs is not None else (0,) * (train.m == 1)
    if len(outs) != train.m:
        raise DataError(f"sindyc-fl: give {train.m} output states (one per input), got {outs}")
    start = time.perf_counter()
    sindyc = SINDYc(grid=[setting]).fit(train)
    coef, pruned, shares = prune_inputs(sindyc, train, input_share)
    sindyc.model.optimizer.coef_ = coef  # so that pysindy prints the pruned model
    x = np.concatenate([t.x for t in train])
    system = IdentifiedSystem(
        sindyc.features,
        coef,
        train.m,
        (x.min(axis=0), x.max(axis=0)),
        outs,
        train.state_names,
    )
    return ControlFit(
        system=system,
        hyperparameters=setting,
        pruned=pruned,
        shares=shares,
        seconds=time.perf_counter() - start,
        trajectories=train.num_trajectories,
        equations=list(sindyc.equations),
    )


def column_states(features: AffineFeatures, n: int, m: int) -> np.ndarray:
    """Which states each library column depends on: ``(columns, n)`` bool, pysindy's column
    order (the input columns ``poly_g(x) u_j`` count their ``poly_g`` states)."""
    waves = np.zeros((2 * features.fourier * n, n), dtype=bool)
    for k in range(features.fourier):
        for i in range(n):
            waves[2 * (k * n + i) : 2 * (k * n + i) + 2, i] = True
    blocks = [features.powers_f > 0, waves]
    if features.powers_p is not None and features.fourier:
        poly = features.powers_p > 0
        blocks.append((waves[:, None, :] | poly[None, :, :]).reshape(-1, n))
    blocks.append(np.repeat(features.powers_g > 0, m, axis=0))  # i outer, input j inner
    return np.concatenate(blocks, axis=0)


def chain_structure(features: AffineFeatures, n: int, m: int) -> np.ndarray:
    """``(n, columns)`` bool: the columns row ``i`` may keep.

    One input: the strict-feedback chain ``x_i' = f_i(x_1, ..., x_{i+1})`` (``i < n``),
    ``x_n' = f_n(x) + g_n(x) u``, whose output ``x_1`` has relative degree n wherever
    ``d f_i / d x_{i+1} != 0`` (C1 and C3 have it). Several inputs: every column (only the
    input shares prune, see :func:`prune_inputs`).
    """
    depends = column_states(features, n, m)
    columns = depends.shape[0]
    allowed = np.ones((n, columns), dtype=bool)
    if m == 1:
        is_input = np.arange(columns) >= features.drift_size
        for i in range(n - 1):
            allowed[i] = ~depends[:, i + 2 :].any(axis=1) & ~is_input
    return allowed


def prune_inputs(
    sindyc: SINDYc, train: Dataset, input_share: float = INPUT_SHARE
) -> tuple[np.ndarray, list[tuple[int, int]], np.ndarray]:
    """``sindyc``'s coefficients projected on the structure feedback linearization needs.

    For state row ``i`` and input ``j``: ``share_ij = rms(G_ij(x) u_j) / rms(x_i')`` over the
    training samples (``x'`` by pysindy's finite differences). Where ``share_ij <
    input_share`` the columns ``poly_g(x) u_j`` leave row ``i``. With one input, the terms
    outside the strict-feedback chain (:func:`chain_structure`) leave it too, where together
    they explain less than :data:`STRUCTURE_SHARE` of the row (else the row keeps them, and
    the controller says it finds no relative degree n). A changed row is refitted by STLSQ
    (the fit's own threshold and ridge) on its remaining columns.

    Returns:
        ``(coefficients (n, columns), pruned [(i, j), ...] (the inputs removed from rows),
        shares (n, m))``.
    """
    ps = require_pysindy()
    hp = sindyc.hyperparameters or {}
    threshold, alpha = float(hp.get("threshold", 0.0)), float(hp.get("alpha", 1e-6))
    differences = sindyc.model.differentiation_method
    xs = [np.asarray(t.x, dtype=np.float64) for t in train]
    us = [np.asarray(t.u, dtype=np.float64).reshape(len(t.u), -1) for t in train]
    x_dot = np.concatenate([np.asarray(differences(x, t=train.dt)) for x in xs])
    x_all, u_all = np.concatenate(xs), np.concatenate(us)
    u_in = torch.from_numpy(u_all[:, 0] if train.m == 1 else u_all)
    theta = sindyc.features(torch.from_numpy(x_all), u_in).numpy()  # (N, columns)
    coef = np.array(sindyc.coefficients, dtype=np.float64)
    n, m, start = coef.shape[0], train.m, sindyc.features.drift_size
    inputs = [np.arange(start + j, theta.shape[1], m) for j in range(m)]
    scale = np.sqrt(np.mean(x_dot**2, axis=0))
    scale = np.where(scale > 0, scale, 1.0)

    def share(i: int, cols: np.ndarray) -> float:
        return float(np.sqrt(np.mean((theta[:, cols] @ coef[i, cols]) ** 2))) / scale[i]

    shares = np.array([[share(i, cols) for cols in inputs] for i in range(n)])
    keep = chain_structure(sindyc.features, n, m)
    for i in range(n):
        outside = np.flatnonzero(~keep[i])
        if outside.size and share(i, outside) >= STRUCTURE_SHARE:
            keep[i] = True  # the data contradict the chain here: keep the row as fitted
        for j, cols in enumerate(inputs):
            if shares[i, j] < input_share:
                keep[i, cols] = False
    pruned = [(i, j) for i in range(n) for j in range(m) if not keep[i, inputs[j]].any()]
    for i in range(n):
        if keep[i].all():
            continue
        columns = np.flatnonzero(keep[i])
        optimizer = compressed_stlsq(ps, threshold, alpha).fit(theta[:, columns], x_dot[:, i])
        coef[i] = 0.0
        coef[i, columns] = np.asarray(optimizer.coef_, dtype=np.float64).reshape(-1)
    return coef, pruned, shares


def sindyc_fl_controller(model: IdentifiedSystem, dt: float, **design: Any) -> AnalyticController:
    """The analytic controller of the identified model, exactly as the exact law's of the
    true one: ``AnalyticController(model, dt, **design)``."""
    return AnalyticController(model, dt, **design)
