"""Single-step prediction error on a grid over the training domain (the paper's Fig. 3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models import FLNet
from ..systems import ControlAffineSystem
from .prediction import one_step_truth, predict_one_step

__all__ = ["SingleStepSlice", "single_step_slice"]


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


def single_step_slice(
    model: FLNet,
    system: ControlAffineSystem,
    fixed_state: int,
    varied_state: int,
    u_max: float,
    fixed_count: int = 5,
    points: int = 101,
    seed: int = 0,
    substeps: int = 10,
) -> SingleStepSlice:
    """One-step errors with ``fixed_state`` at ``fixed_count`` values across the training box
    and ``varied_state`` swept over the box; inputs uniform on [-u_max, u_max] (seeded)."""
    low, high = (np.asarray(b, dtype=np.float64) for b in system.initial_box)
    fixed = np.linspace(low[fixed_state], high[fixed_state], fixed_count)
    varied = np.linspace(low[varied_state], high[varied_state], points)
    x0 = np.zeros((fixed_count, points, system.n))
    x0[:, :, fixed_state] = fixed[:, None]
    x0[:, :, varied_state] = varied[None, :]
    rng = np.random.default_rng(seed)
    u0 = rng.uniform(-u_max, u_max, size=(fixed_count, points))
    flat_x, flat_u = x0.reshape(-1, system.n), u0.reshape(-1)
    truth = one_step_truth(system, flat_x, flat_u, model.dt, substeps)
    pred = predict_one_step(model, flat_x, flat_u)
    errors = np.linalg.norm(pred - truth, axis=1).reshape(fixed_count, points)
    return SingleStepSlice(
        fixed_state=fixed_state,
        varied_state=varied_state,
        fixed_values=fixed,
        varied_values=varied,
        errors=errors,
        inputs=u0,
        dt=model.dt,
    )
