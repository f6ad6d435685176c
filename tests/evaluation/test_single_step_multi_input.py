"""Single-step errors for multi-input systems (issue 10): the truth and a model's one step."""

from __future__ import annotations

import numpy as np
import torch
from scipy.integrate import solve_ivp

from flinn.evaluation.single_step import (
    predict_single_step,
    single_step_on_box,
    single_step_slice,
    single_step_truth,
)
from flinn.models import FLNet
from flinn.systems import get_system

torch.set_num_threads(1)


def test_the_truth_is_the_arm_integrated_under_held_torques() -> None:
    arm = get_system("arm")
    rng = np.random.default_rng(0)
    x0, u0 = rng.uniform(-1, 1, size=(3, 4)), rng.uniform(-2, 2, size=(3, 2))
    truth = single_step_truth(arm, x0, u0, dt=0.01)
    for x, u, got in zip(x0, u0, truth, strict=True):

        def rhs(_t: float, y: np.ndarray, u: np.ndarray = u) -> np.ndarray:
            xt, ut = torch.tensor(y[None]), torch.tensor(u[None])
            return arm.dynamics(xt, ut)[0].numpy()

        ref = solve_ivp(rhs, (0.0, 0.01), x, rtol=1e-12, atol=1e-12).y[:, -1]
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


def test_a_two_input_model_steps_with_one_input_pair_per_sample() -> None:
    arm = get_system("arm")
    model = FLNet(4, 0.005, {"inputs": 2, "indices": [2, 2]}).double().eval()
    rng = np.random.default_rng(1)
    x0, u0 = rng.uniform(-1, 1, size=(6, 4)), rng.uniform(-2, 2, size=(6, 2))
    one = predict_single_step(model, x0, u0)
    # Each sample alone gives the same step: the inputs are not mixed across samples.
    alone = np.concatenate(
        [predict_single_step(model, x0[i : i + 1], u0[i : i + 1]) for i in range(6)]
    )
    np.testing.assert_allclose(one, alone, rtol=0, atol=1e-12)
    # The second input moves the prediction (it is not dropped).
    shifted = u0.copy()
    shifted[:, 1] += 1.0
    assert np.abs(predict_single_step(model, x0, shifted) - one).max() > 1e-6
    box = single_step_on_box(model, arm, u_max=np.array([4.0, 1.5]), count=50)
    assert box.mean.shape == (4,) and box.count == 50 and np.isfinite(box.mean).all()
    grid = single_step_slice(model, arm, 0, 1, u_max=np.array([4.0, 1.5]), points=7)
    assert grid.errors.shape == (5, 7) and grid.inputs.shape == (5, 7, 2)
    assert (np.abs(grid.inputs) <= [4.0, 1.5]).all()
