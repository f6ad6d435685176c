"""Batched open-loop rollouts for peers: a discrete map or an ODE, with a blow-up guard.

Every trajectory of a dataset is rolled out at once (ragged datasets are padded with each
trajectory's last input and cut back). The input is held constant over each sampling period
(zero-order hold of the logged samples: ``u(t) = u[k]`` on ``[k dt, (k+1) dt)``), which is what
a peer knows of the input. A trajectory whose state becomes non-finite or leaves the guard
bound is marked blown up, frozen, and NaN from that sample on, so one diverging rollout never
crashes an evaluation or turns a mean astronomic.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from ...data import Dataset
from ...simulate import rk4_step
from .base import GUARD_FACTOR, PeerPrediction, guard_bound

__all__ = ["GUARD_FACTOR", "guard_bound", "rollout_map", "rollout_ode"]


def _padded(dataset: Dataset) -> tuple[Tensor, Tensor, np.ndarray]:
    """First states (N, n), inputs (N, K_max+1) (or (N, K_max+1, m) for m inputs) padded with
    each last value, lengths (N,)."""
    lengths = dataset.lengths
    longest = int(lengths.max())
    inputs = () if dataset.m == 1 else (dataset.m,)
    u = np.empty((dataset.num_trajectories, longest, *inputs))
    for i, t in enumerate(dataset):
        u[i, : len(t.u)] = t.u
        u[i, len(t.u) :] = t.u[-1]
    x0 = np.stack([t.x[0] for t in dataset])
    return torch.from_numpy(x0), torch.from_numpy(u), lengths


def rollout_map(
    dataset: Dataset,
    step: Callable[[Tensor, Tensor], Tensor],
    bound: np.ndarray,
    start: Callable[[Tensor], Tensor] | None = None,
    read: Callable[[Tensor], Tensor] | None = None,
) -> PeerPrediction:
    """Roll out a discrete-time model ``y[k+1] = step(y[k], u[k])`` on every trajectory.

    ``y`` is the model's own state (batch, p), ``u`` (batch,) the logged input at sample k
    ((batch, m) for m inputs).
    ``start`` maps first states (batch, n) to ``y`` (default: identity) and ``read`` maps ``y``
    back to states (default: identity), for models that run in a lifted space.
    """
    x0, u, lengths = _padded(dataset)
    count, steps = u.shape[:2]
    limit = torch.from_numpy(np.asarray(bound, dtype=np.float64))
    y = start(x0) if start is not None else x0
    out = torch.full((count, steps, x0.shape[1]), float("nan"), dtype=torch.float64)
    out[:, 0] = x0
    first_bad = np.full(count, steps)
    blown = torch.zeros(count, dtype=torch.bool)
    with torch.no_grad():
        for k in range(steps - 1):
            y_new = step(y, u[:, k])
            x_new = read(y_new) if read is not None else y_new
            bad = ~(torch.isfinite(x_new).all(dim=1) & (x_new.abs() <= limit).all(dim=1))
            fresh = bad & ~blown
            if bool(fresh.any()):
                first_bad[fresh.numpy()] = k + 1
                blown |= fresh
            # Blown rows keep their last good state (their outputs stay NaN from here on).
            y = torch.where(blown.reshape(-1, *([1] * (y.ndim - 1))), y, y_new)
            out[:, k + 1] = torch.where(blown[:, None], out[:, k + 1], x_new)
    x_hat = out.numpy()
    preds = []
    for i, n_i in enumerate(lengths):
        p = x_hat[i, :n_i].copy()
        p[first_bad[i] :] = np.nan
        preds.append(p)
    return PeerPrediction(x_hat=preds, blown_up=first_bad < lengths)


def rollout_ode(
    dataset: Dataset,
    rhs: Callable[[Tensor, Tensor], Tensor],
    bound: np.ndarray,
    substeps: int = 1,
) -> PeerPrediction:
    """Roll out ``x' = rhs(x, u)`` with flinn's RK4, ``substeps`` steps per sampling period.

    ``rhs`` takes states (batch, n) and inputs (batch,) (or (batch, m)); the input is held
    at ``u[k]`` over period k (zero-order hold of the logged samples).
    """
    h = dataset.dt / substeps

    def advance(x: Tensor, u_k: Tensor) -> Tensor:
        for s in range(substeps):
            x = rk4_step(lambda _t, xx: rhs(xx, u_k), s * h, x, h)
        return x

    return rollout_map(dataset, advance, bound)
