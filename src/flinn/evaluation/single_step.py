"""Single-step (one sampling period) prediction errors: on data, on the box, on a grid (Fig. 3)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..data import Dataset
from ..models import FLNet
from ..simulate import rk4
from ..systems import ControlAffineSystem

__all__ = [
    "SingleStepError",
    "SingleStepSlice",
    "predict_single_step",
    "single_step_on_box",
    "single_step_on_dataset",
    "single_step_slice",
    "single_step_truth",
]


@dataclass(frozen=True)
class SingleStepError:
    """|x_hat(t + T) - x(t + T)| over a set of samples: mean and std per state (n,)."""

    mean: np.ndarray
    std: np.ndarray
    count: int

    @classmethod
    def of(cls, x_hat: np.ndarray, x: np.ndarray) -> SingleStepError:
        """The statistics of predictions ``x_hat`` against truths ``x``, both (S, n)."""
        err = np.abs(np.asarray(x_hat) - np.asarray(x))
        return cls(mean=err.mean(axis=0), std=err.std(axis=0), count=len(err))

    def to_json(self) -> dict[str, Any]:
        return {
            "mean_abs_error": self.mean.tolist(),
            "std_abs_error": self.std.tolist(),
            "samples": self.count,
        }


@dataclass(frozen=True)
class SingleStepSlice:
    """||x_hat(T) - x(T)|| over a 2-D slice of the state space after one sampling period T.

    Attributes:
        fixed_state, varied_state: indices of the state held at each of ``fixed_values`` and
            of the state swept over ``varied_values``; other states are 0.
        fixed_values: (F,) values of the fixed state.
        varied_values: (G,) values of the swept state.
        errors: (F, G) Euclidean norm of the one-step prediction error.
        inputs: (F, G) the random input applied at each point (held over the period).
        dt: the period T, seconds.
    """

    fixed_state: int
    varied_state: int
    fixed_values: np.ndarray
    varied_values: np.ndarray
    errors: np.ndarray
    inputs: np.ndarray
    dt: float


def _random_inputs(
    rng: np.random.Generator, u_max: float | np.ndarray, m: int, shape: tuple[int, ...]
) -> np.ndarray:
    """Inputs uniform on [-u_max, u_max], shape ``shape`` (one input) or ``(*shape, m)``.

    ``u_max`` is one bound, or one per input (m,) for several inputs.
    """
    if m == 1:
        return rng.uniform(-u_max, u_max, size=shape)
    bound = np.broadcast_to(np.asarray(u_max, dtype=np.float64), (m,))
    return rng.uniform(-bound, bound, size=(*shape, m))


def single_step_slice(
    model: FLNet,
    system: ControlAffineSystem,
    fixed_state: int,
    varied_state: int,
    u_max: float | np.ndarray,
    fixed_count: int = 5,
    points: int = 101,
    seed: int = 0,
    substeps: int = 10,
) -> SingleStepSlice:
    """One-step errors with ``fixed_state`` at ``fixed_count`` values across the training box
    and ``varied_state`` swept over the box; inputs uniform on [-u_max, u_max] (seeded;
    ``inputs`` is (F, G, m) for m inputs, ``u_max`` one bound or one per input)."""
    low, high = (np.asarray(b, dtype=np.float64) for b in system.initial_box)
    fixed = np.linspace(low[fixed_state], high[fixed_state], fixed_count)
    varied = np.linspace(low[varied_state], high[varied_state], points)
    x0 = np.zeros((fixed_count, points, system.n))
    x0[:, :, fixed_state] = fixed[:, None]
    x0[:, :, varied_state] = varied[None, :]
    pred, truth, u0 = _one_period(model, system, x0.reshape(-1, system.n), u_max, seed, substeps)
    return SingleStepSlice(
        fixed_state=fixed_state,
        varied_state=varied_state,
        fixed_values=fixed,
        varied_values=varied,
        errors=np.linalg.norm(pred - truth, axis=1).reshape(fixed_count, points),
        inputs=u0.reshape(fixed_count, points, *u0.shape[1:]),
        dt=model.dt,
    )


def _one_period(
    model: FLNet,
    system: ControlAffineSystem,
    x0: np.ndarray,
    u_max: float | np.ndarray,
    seed: int,
    substeps: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted and true states (S, n) one period after ``x0`` (S, n) under inputs uniform
    on [-u_max, u_max] (seeded), and those inputs, (S,) or (S, m)."""
    u0 = _random_inputs(np.random.default_rng(seed), u_max, model.m, (len(x0),))
    truth = single_step_truth(system, x0, u0, model.dt, substeps)
    return predict_single_step(model, x0, u0), truth, u0


def predict_single_step(
    model: FLNet, x0: np.ndarray, u0: np.ndarray, chunk: int = 65536
) -> np.ndarray:
    """Algorithm 1 for one period: x_hat(T) from states (S, n) and inputs (S,) (or (S, m)
    for m inputs), as (S, n)."""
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


def single_step_truth(
    system: ControlAffineSystem, x0: np.ndarray, u0: np.ndarray, dt: float, substeps: int = 10
) -> np.ndarray:
    """The true x(T) from states (S, n) under inputs (S,) (or (S, m) for a multi-input
    system) held for one period dt (RK4)."""
    start = torch.as_tensor(np.asarray(x0, dtype=np.float64))
    held = np.asarray(u0, dtype=np.float64).reshape(len(start), 1, -1).repeat(2, axis=1)
    return rk4(system, start, held, dt, 1, substeps, hold="zoh")[:, 1].numpy()


def single_step_on_dataset(model: FLNet, dataset: Dataset) -> SingleStepError:
    """One-period prediction errors from every recorded sample that has a successor.

    x_hat predicts x at the next sample from the current measured state and input.
    """
    dataset.check_compatible(n=model.n, dt=model.dt)
    starts = np.concatenate([t.x[:-1] for t in dataset])
    inputs = np.concatenate([t.u[:-1] for t in dataset])
    targets = np.concatenate([t.x[1:] for t in dataset])
    return SingleStepError.of(predict_single_step(model, starts, inputs), targets)


def single_step_on_box(
    model: FLNet,
    system: ControlAffineSystem,
    u_max: float | np.ndarray,
    count: int = 10000,
    seed: int = 0,
    substeps: int = 10,
) -> SingleStepError:
    """One-period prediction errors from random states of ``system.initial_box``.

    States are uniform on the box and inputs uniform on [-u_max, u_max] (one bound, or one
    per input for m inputs), held constant over the period; the truth comes from RK4 on the
    true system. The box holds states the data never visits, so this is a harder test than
    :func:`single_step_on_dataset`.
    """
    x0 = system.sample_initial_states(count, torch.Generator().manual_seed(seed)).numpy()
    pred, truth, _ = _one_period(model, system, x0, u_max, seed, substeps)
    return SingleStepError.of(pred, truth)
