"""Learned-model predictions on whole datasets: open-loop trajectories and single steps."""

from __future__ import annotations

import numpy as np
import torch

from ..data import Dataset
from ..models import FLNet
from ..signals import ConstantInput
from ..simulate import rk4
from ..systems import ControlAffineSystem

__all__ = [
    "one_step_truth",
    "predict_dataset",
    "predict_one_step",
    "predict_single_step",
    "single_step_on_box",
]


def _check(model: FLNet, dataset: Dataset) -> None:
    dataset.check_compatible(n=model.n, dt=model.dt)


def predict_dataset(model: FLNet, dataset: Dataset, chunk: int = 64) -> list[np.ndarray]:
    """Algorithm 1 over every whole trajectory, open loop from its first state.

    Returns one float64 array per trajectory, shape (K_i+1, n), with row 0 the measured
    initial state and row k the prediction of x(k dt) from x(0) and the inputs (v from the
    measured states, as in Algorithm 1).
    """
    _check(model, dataset)
    ref = next(model.parameters())
    trajs = list(dataset)
    by_length: dict[int, list[int]] = {}
    for i, traj in enumerate(trajs):
        by_length.setdefault(len(traj.u), []).append(i)
    results: list[np.ndarray] = [np.empty(0)] * len(trajs)
    with torch.no_grad():
        for members in by_length.values():
            for s in range(0, len(members), chunk):
                idx = members[s : s + chunk]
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


def predict_one_step(
    model: FLNet, x0: np.ndarray, u0: np.ndarray, chunk: int = 65536
) -> np.ndarray:
    """Algorithm 1 for one period: x_hat(T) from states (S, n) and inputs (S,), as (S, n)."""
    ref = next(model.parameters())
    preds = []
    with torch.no_grad():
        for s in range(0, len(x0), chunk):
            x = torch.as_tensor(x0[s : s + chunk], dtype=ref.dtype, device=ref.device)
            u = torch.as_tensor(u0[s : s + chunk], dtype=ref.dtype, device=ref.device)
            # A window of m = 1 step; its second sample is not used.
            x_hat = model.predict(torch.stack([x, x], dim=1), torch.stack([u, u], dim=1))
            preds.append(x_hat[:, 0].double().cpu().numpy())
    return np.concatenate(preds)


def one_step_truth(
    system: ControlAffineSystem, x0: np.ndarray, u0: np.ndarray, dt: float, substeps: int = 10
) -> np.ndarray:
    """The true x(T) from states (S, n) under inputs (S,) held for one period dt (RK4)."""
    start = torch.as_tensor(np.asarray(x0, dtype=np.float64))
    return rk4(system, start, ConstantInput(len(u0), u0), dt, 1, substeps)[:, 1].numpy()


def predict_single_step(model: FLNet, dataset: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """One-period predictions from every recorded sample.

    Returns (x_hat, x): both (S, n) float64, S = all samples that have a successor; x_hat[s]
    predicts x at the next sample from the current measured state and input.
    """
    _check(model, dataset)
    starts = np.concatenate([t.x[:-1] for t in dataset])
    inputs = np.concatenate([t.u[:-1] for t in dataset])
    targets = np.concatenate([t.x[1:] for t in dataset])
    return predict_one_step(model, starts, inputs), targets


def single_step_on_box(
    model: FLNet,
    system: ControlAffineSystem,
    u_max: float,
    count: int = 10000,
    seed: int = 0,
    substeps: int = 10,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One-period predictions from random states of ``system.initial_box``.

    States are uniform on the box and inputs uniform on [-u_max, u_max], held constant over
    the period; the truth comes from RK4 on the true system. The box holds states the data
    never visits, so this is a harder test than :func:`predict_single_step`.

    Returns (x0, u0, x_hat, x_next): (count, n), (count,), (count, n), (count, n).
    """
    gen = torch.Generator().manual_seed(seed)
    x0 = system.sample_initial_states(count, gen).numpy()
    u0 = np.random.default_rng(seed).uniform(-u_max, u_max, size=count)
    return (
        x0,
        u0,
        predict_one_step(model, x0, u0),
        one_step_truth(system, x0, u0, model.dt, substeps),
    )
