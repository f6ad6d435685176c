"""Peers on multi-input data (issue 10): DMDc, EDMDc and SINDYc with u of shape (K+1, m)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest
import torch
from torch import Tensor

from flinn.data import Dataset
from flinn.errors import DataError
from flinn.evaluation.peers import DMDc, EDMDc, SINDYc, SINDYcLinearization, evaluate_peers
from flinn.generation import simulate_dataset
from flinn.systems import ControlAffineSystem

torch.set_num_threads(1)


def linear_data(seed: int = 0, trajectories: int = 4, samples: int = 40):  # noqa: ANN201
    """Trajectories of x[k+1] = A x[k] + B u[k] + c with two random inputs, and (A, B, c)."""
    rng = np.random.default_rng(seed)
    n, m = 3, 2
    a = 0.9 * np.linalg.qr(rng.normal(size=(n, n)))[0]
    b, c = rng.normal(size=(n, m)), rng.normal(size=n)
    u = rng.normal(size=(trajectories, samples, m))
    x = np.empty((trajectories, samples, n))
    x[:, 0] = rng.normal(size=(trajectories, n))
    for k in range(samples - 1):
        x[:, k + 1] = x[:, k] @ a.T + u[:, k] @ b.T + c
    return Dataset(x, u, dt=0.01), a, b, c


def test_dmdc_recovers_a_two_input_linear_system_and_rolls_it_out() -> None:
    data, a, b, c = linear_data()
    peer = DMDc().fit(data)
    assert peer.B.shape == (3, 2)
    np.testing.assert_allclose(peer.A, a, rtol=0, atol=1e-10)
    np.testing.assert_allclose(peer.B, b, rtol=0, atol=1e-10)
    np.testing.assert_allclose(peer.c, c, rtol=0, atol=1e-10)
    prediction = peer.predict(data)
    assert not prediction.blown_up.any()
    for p, t in zip(prediction.x_hat, data, strict=True):
        np.testing.assert_allclose(p, t.x, rtol=0, atol=1e-9)


def test_edmdc_on_two_inputs_has_one_input_column_per_input_and_is_exact_on_linear_data() -> None:
    data, *_ = linear_data(seed=1)
    peer = EDMDc(grid=[{"dictionary": "poly", "degree": 2, "ridge": 0.0}]).fit(data)
    assert peer.L.shape == (peer.K.shape[0], 2)
    prediction = peer.predict(data)  # re-lifted: the state rows of K carry the linear map
    for p, t in zip(prediction.x_hat, data, strict=True):
        np.testing.assert_allclose(p, t.x, rtol=0, atol=1e-7)


@dataclass(frozen=True)
class _Poly2(ControlAffineSystem):
    """Polynomial, control-affine, two inputs: inside a degree-3 SINDYc library."""

    state_names = ("x1", "x2")
    state_units = ("", "")
    input_names = ("u1", "u2")
    input_units = ("", "")
    initial_box = ((-1.5, -1.5), (1.5, 1.5))
    input_box = ((-1.0, -1.0), (1.0, 1.0))
    output_states = (0, 1)
    indices = (1, 1)

    def f(self, x: Tensor) -> Tensor:
        return torch.stack([x[:, 1] - 0.25 * x[:, 0] ** 3, -0.5 * x[:, 0]], dim=1)

    def G(self, x: Tensor) -> Tensor:  # noqa: N802
        g = x.new_zeros(x.shape[0], 2, 2)
        g[:, 0, 1] = 0.5 + 0.2 * x[:, 1]
        g[:, 1, 0] = 1.0 + 0.2 * x[:, 0]
        return g

    def uncertain(self) -> _Poly2:
        return replace(self)


def test_sindyc_identifies_f_and_each_input_field_of_a_two_input_system() -> None:
    pytest.importorskip("pysindy")
    system = _Poly2()
    # Four half-second trajectories leave f and G u confounded; eight of 1 s do not.
    data = simulate_dataset(system, trajectories=8, duration=1.0, rate=1000.0, seed=1)
    assert data.m == 2
    peer = SINDYc(grid=[{"degree": 3, "fourier": 0, "threshold": 0.02}]).fit(data)
    x = torch.tensor(np.random.default_rng(1).uniform(-1.5, 1.5, size=(20, 2)))
    np.testing.assert_allclose(peer.f(x).numpy(), system.f(x).numpy(), rtol=0, atol=2e-3)
    assert peer.g(x).shape == (20, 2, 2)
    np.testing.assert_allclose(peer.g(x).numpy(), system.G(x).numpy(), rtol=0, atol=2e-3)
    prediction = peer.predict(data)
    error = max(np.abs(p - t.x).max() for p, t in zip(prediction.x_hat, data, strict=True))
    assert error < 1e-2


def test_the_sindyc_linearization_refuses_multi_input_data_in_one_line() -> None:
    pytest.importorskip("pysindy")
    data, *_ = linear_data()
    with pytest.raises(DataError, match="single-input data only .* 2 inputs") as info:
        SINDYcLinearization().fit(data)
    assert "\n" not in str(info.value)


def test_data_with_another_input_count_is_refused_in_one_line() -> None:
    two, *_ = linear_data()
    one = Dataset(two.x, two.u[..., 0], dt=two.dt)
    with pytest.raises(DataError, match="validation data have 1 inputs but the training data"):
        DMDc().fit(two, one)
    with pytest.raises(DataError, match="training data have 2 inputs but the test data have 1"):
        evaluate_peers(["dmdc"], two, one, horizons=[0.1])
