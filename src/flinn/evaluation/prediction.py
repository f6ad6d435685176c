"""Learned-model predictions of whole trajectories, open loop (Algorithm 1)."""

from __future__ import annotations

import numpy as np
import torch

from ..data import Dataset
from ..models import FLNet

__all__ = ["predict_dataset"]

#: Samples per ``model.predict`` call: bounds the networks' activations (a 64-wide float32
#: layer on 2^18 samples is 64 MiB) whatever the trajectories' length.
_SAMPLES_PER_CALL = 1 << 18


def _check(model: FLNet, dataset: Dataset) -> None:
    dataset.check_compatible(n=model.n, dt=model.dt)


def predict_dataset(model: FLNet, dataset: Dataset, chunk: int = 64) -> list[np.ndarray]:
    """Algorithm 1 over every whole trajectory, open loop from its first state.

    Returns one float64 array per trajectory, shape (K_i+1, n), with row 0 the measured
    initial state and row k the prediction of x(k dt) from x(0) and the inputs (v from the
    measured states, as in Algorithm 1). Trajectories of one length are predicted ``chunk``
    at a time, fewer where they are long, so memory stays linear in the longest one.
    """
    _check(model, dataset)
    ref = next(model.parameters())
    trajs = list(dataset)
    by_length: dict[int, list[int]] = {}
    for i, traj in enumerate(trajs):
        by_length.setdefault(len(traj.u), []).append(i)
    results: list[np.ndarray] = [np.empty(0)] * len(trajs)
    with torch.no_grad():
        for length, members in by_length.items():
            step = max(1, min(chunk, _SAMPLES_PER_CALL // length))
            for s in range(0, len(members), step):
                idx = members[s : s + step]
                x = np.stack([trajs[i].x for i in idx])
                u = np.stack([trajs[i].u for i in idx])
                x_hat = model.predict(
                    torch.as_tensor(x, dtype=ref.dtype, device=ref.device),
                    torch.as_tensor(u, dtype=ref.dtype, device=ref.device),
                )
                x_hat = x_hat.double().cpu().numpy()
                for j, i in enumerate(idx):
                    results[i] = np.concatenate([x[j, :1], x_hat[j]])
    return results
