"""DMDc: a linear discrete-time model with an offset, ``x[k+1] = A x[k] + B u[k] + c``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ...data import Dataset
from ...systems import ControlAffineSystem
from .base import Peer, PeerPrediction
from .rollout import rollout_map

__all__ = ["DMDc", "one_step_pairs"]


def one_step_pairs(dataset: Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every one-period pair of a dataset: ``x[k]`` (M, n), ``u[k]``, ``x[k+1]`` (M, n).

    ``u[k]`` is (M,) for one input and (M, m) for m inputs.
    """
    x = np.concatenate([t.x[:-1] for t in dataset])
    u = np.concatenate([t.u[:-1] for t in dataset])
    x_next = np.concatenate([t.x[1:] for t in dataset])
    return x, u, x_next


class DMDc(Peer):
    """Dynamic mode decomposition with control, plus a constant offset.

    ``[A B c] = argmin sum_k |x[k+1] - A x[k] - B u[k] - c|^2`` over every one-period pair of
    the training trajectories, in closed form (least squares, no truncation). The offset lets
    the model carry an equilibrium away from the origin (a drift that is not zero at x = 0).
    It has no hyper-parameters.

    Attributes (after fit): ``A`` (n, n), ``B`` (n,) for one input or (n, m) for m inputs,
    ``c`` (n,), float64.

    Example:
        >>> import numpy as np
        >>> from flinn.data import Dataset
        >>> x = np.zeros((1, 4, 1)); u = np.array([[1.0, 0.0, 1.0, 0.0]])
        >>> for k in range(3): x[0, k + 1] = 0.5 * x[0, k] + 2.0 * u[0, k] + 1.0
        >>> peer = DMDc().fit(Dataset(x, u, dt=0.1))
        >>> np.round([peer.A[0, 0], peer.B[0], peer.c[0]], 12).tolist()
        [0.5, 2.0, 1.0]
    """

    name = "dmdc"

    def candidates(self, train: Dataset) -> list[dict[str, Any]]:
        return [{}]

    def _fit(self, train: Dataset, hyperparameters: Mapping[str, Any]) -> None:
        x, u, x_next = one_step_pairs(train)
        theta = np.column_stack([x, u, np.ones(len(u))])
        coef, *_ = np.linalg.lstsq(theta, x_next, rcond=None)
        n, m = train.n, train.m
        self.A, self.c = coef[:n].T.copy(), coef[n + m].copy()
        self.B = coef[n].copy() if m == 1 else coef[n : n + m].T.copy()
        self._fitted_on(train)

    def predict(
        self, dataset: Dataset, system: ControlAffineSystem | None = None
    ) -> PeerPrediction:
        self._require_fit()
        a, b, c = (torch.from_numpy(np.asarray(m)) for m in (self.A.T, self.B.T, self.c))

        def step(x: Tensor, u: Tensor) -> Tensor:
            return x @ a + (u[:, None] * b if u.ndim == 1 else u @ b) + c

        return rollout_map(dataset, step, self._bound)
