"""EDMDc: a linear model in a lifted space, ``psi(x[k+1]) ~ K psi(x[k]) + L u[k]``.

The formulation is pykoopman's ``EDMDc`` (Korda and Mezic, Automatica 2018): with
``V = [Psi(X); U]`` and ``W = Psi(X')`` (one column per one-period pair),
``[K L] = W V^T (V V^T)^+``, here with an optional ridge term (``ridge`` relative to the mean
diagonal of ``V V^T``). Two ways to predict:

* ``relift=True`` (flinn's default, peer ``edmdc``): read the state out of the predicted
  lifted vector and lift it again at every step, ``x[k+1] = C (K psi(x[k]) + L u[k])``;
* ``relift=False`` (peer ``edmdc-lifted``, pykoopman's ``simulate``): propagate the lifted
  vector linearly, ``psi[k+1] = K psi[k] + L u[k]``, and read ``x[k] = C psi[k]``.

Re-lifting keeps the lifted vector on the dictionary's manifold; on a forced Van der Pol it
took the error at 1 s from 0.45 to 0.007.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from ...data import Dataset
from ...errors import ArgumentError
from ...systems import ControlAffineSystem
from .base import Peer, PeerPrediction
from .dictionaries import Dictionary, polynomial_dictionary, rbf_dictionary
from .dmdc import one_step_pairs
from .rollout import rollout_map

__all__ = ["EDMDc", "LiftedEDMDc", "edmdc_operator"]


def edmdc_operator(
    psi: np.ndarray, u: np.ndarray, psi_next: np.ndarray, ridge: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """``K`` (p, p) and ``L`` (p,), or (p, m) for m inputs, minimizing
    ``|Psi' - K Psi - L U|^2 + lam |[K L]|^2``.

    pykoopman's normal equations, ``[K L] = W V^T (V V^T + lam I)^+`` with ``V = [Psi; U]``
    and ``W = Psi'`` (samples as columns): the Gram matrix is (p+1, p+1) whatever the number
    of samples, where an SVD least-squares solve of the (M, p+1) system took seconds.

    Args:
        psi: lifted states, one row per sample (M, p).
        u: inputs (M,), or (M, m) for m inputs.
        psi_next: lifted next states (M, p).
        ridge: ``lam`` relative to ``trace(V V^T) / (p + 1)``; 0 is pykoopman's pseudo-inverse.
    """
    v = np.column_stack([psi, u])
    gram = v.T @ v
    if ridge > 0:
        gram = gram + ridge * np.trace(gram) / len(gram) * np.eye(len(gram))
    coef = (psi_next.T @ v) @ np.linalg.pinv(gram, hermitian=True)
    p = psi.shape[1]
    return coef[:, :p].copy(), (coef[:, p] if u.ndim == 1 else coef[:, p:]).copy()


class EDMDc(Peer):
    """Extended DMD with control on a polynomial or RBF dictionary.

    Hyper-parameters: ``dictionary`` ("poly" with ``degree``, or "rbf" with ``centers``,
    ``width`` (standardized units) and ``seed``), and ``ridge``. The default grid tries
    polynomials of degree 2-4 and 25-100 RBFs of three widths, each with two ridge values.

    Predicts by re-lifting the state at every step; :class:`LiftedEDMDc` propagates the
    lifted vector instead.

    Args:
        grid: hyper-parameter settings to choose from (default: :meth:`candidates`).

    Attributes (after fit): ``dictionary`` (:class:`Dictionary`), ``K`` (p, p), ``L`` (p,)
    for one input or (p, m) for m inputs.
    """

    name = "edmdc"
    relift: ClassVar[bool] = True

    def candidates(self, train: Dataset) -> list[dict[str, Any]]:
        grid: list[dict[str, Any]] = []
        for ridge in (0.0, 1e-6):
            grid += [{"dictionary": "poly", "degree": d, "ridge": ridge} for d in (2, 3, 4)]
        for ridge in (1e-8, 1e-4):
            grid += [
                {"dictionary": "rbf", "centers": m, "width": w, "seed": 0, "ridge": ridge}
                for m in (25, 50, 100)
                for w in (0.5, 1.0, 2.0)
            ]
        return grid

    def _fit(self, train: Dataset, hyperparameters: Mapping[str, Any]) -> None:
        hp = dict(hyperparameters)
        x, u, x_next = one_step_pairs(train)
        kind = hp.get("dictionary", "poly")
        if kind == "poly":
            dictionary = polynomial_dictionary(x, int(hp.get("degree", 2)))
        elif kind == "rbf":
            dictionary = rbf_dictionary(
                x, int(hp.get("centers", 50)), float(hp.get("width", 1.0)), int(hp.get("seed", 0))
            )
        else:
            raise ArgumentError(f"{self.name}: dictionary must be 'poly' or 'rbf', got {kind!r}")
        ridge = float(hp.get("ridge", 0.0))
        if not (np.isfinite(ridge) and ridge >= 0):
            raise ArgumentError(f"{self.name}: ridge must be >= 0, got {ridge!r}")
        with torch.no_grad():
            psi = dictionary.lift(torch.from_numpy(x)).numpy()
            psi_next = dictionary.lift(torch.from_numpy(x_next)).numpy()
        self.K, self.L = edmdc_operator(psi, u, psi_next, ridge)
        self.dictionary: Dictionary = dictionary
        self._fitted_on(train)

    def predict(
        self, dataset: Dataset, system: ControlAffineSystem | None = None
    ) -> PeerPrediction:
        self._require_fit()
        kt, lt = torch.from_numpy(self.K.T.copy()), torch.from_numpy(self.L.T.copy())
        lift, read = self.dictionary.lift, self.dictionary.read

        def advance(psi: Tensor, u: Tensor) -> Tensor:
            return psi @ kt + (u[:, None] * lt if u.ndim == 1 else u @ lt)

        if self.relift:
            return rollout_map(dataset, lambda x, u: read(advance(lift(x), u)), self._bound)
        return rollout_map(dataset, advance, self._bound, start=lift, read=read)


class LiftedEDMDc(EDMDc):
    """EDMDc that propagates the lifted vector linearly, as pykoopman's ``simulate`` does."""

    name = "edmdc-lifted"
    relift = False
