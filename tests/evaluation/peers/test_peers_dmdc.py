"""DMDc: exact recovery of a linear system with an offset, and its rollout."""

from __future__ import annotations

import numpy as np
import torch

from flinn.data import Dataset
from flinn.evaluation.peers import DMDc

torch.set_num_threads(1)


def linear_data(seed: int = 0, trajectories: int = 4, samples: int = 40):  # noqa: ANN201
    """Trajectories of x[k+1] = A x[k] + B u[k] + c with random inputs, and (A, B, c)."""
    rng = np.random.default_rng(seed)
    n = 3
    a = 0.9 * np.linalg.qr(rng.normal(size=(n, n)))[0]  # spectral radius 0.9: no blow-up
    b, c = rng.normal(size=n), rng.normal(size=n)
    u = rng.normal(size=(trajectories, samples))
    x = np.empty((trajectories, samples, n))
    x[:, 0] = rng.normal(size=(trajectories, n))
    for k in range(samples - 1):
        x[:, k + 1] = x[:, k] @ a.T + u[:, k, None] * b + c
    return Dataset(x, u, dt=0.01), a, b, c


def test_recovers_a_linear_system_with_offset_exactly() -> None:
    data, a, b, c = linear_data()
    peer = DMDc().fit(data)
    np.testing.assert_allclose(peer.A, a, rtol=0, atol=1e-10)
    np.testing.assert_allclose(peer.B, b, rtol=0, atol=1e-10)
    np.testing.assert_allclose(peer.c, c, rtol=0, atol=1e-10)
    assert peer.hyperparameters == {} and peer.fit_seconds >= 0


def test_fit_is_the_closed_form_least_squares_solution_on_noisy_data() -> None:
    data, *_ = linear_data(seed=1)
    rng = np.random.default_rng(2)
    noisy = Dataset(data.x + 0.01 * rng.normal(size=data.x.shape), data.u, data.dt)
    peer = DMDc().fit(noisy)
    x, u = noisy.x[:, :-1].reshape(-1, 3), noisy.u[:, :-1].reshape(-1)
    theta = np.column_stack([x, u, np.ones(len(u))])
    y = noisy.x[:, 1:].reshape(-1, 3)
    coef = np.linalg.solve(theta.T @ theta, theta.T @ y)  # the normal equations
    np.testing.assert_allclose(np.column_stack([peer.A, peer.B, peer.c]), coef.T, atol=1e-10)


def test_rollout_reproduces_the_linear_trajectories() -> None:
    data, *_ = linear_data(seed=3)
    prediction = DMDc().fit(data).predict(data)
    assert not prediction.blown_up.any()
    for p, t in zip(prediction.x_hat, data, strict=True):
        np.testing.assert_allclose(p, t.x, rtol=0, atol=1e-9)


def test_ragged_data_rolls_out_each_trajectory_to_its_own_length() -> None:
    data, *_ = linear_data(seed=4)
    ragged = Dataset(
        [t.x[: 40 - 5 * i] for i, t in enumerate(data)],
        [t.u[: 40 - 5 * i] for i, t in enumerate(data)],
        data.dt,
    )
    prediction = DMDc().fit(data).predict(ragged)
    assert [len(p) for p in prediction.x_hat] == [40, 35, 30, 25]
    for p, t in zip(prediction.x_hat, ragged, strict=True):
        np.testing.assert_allclose(p, t.x, rtol=0, atol=1e-9)
