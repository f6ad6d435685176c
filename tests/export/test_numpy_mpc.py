"""The numpy MPC runtime agrees with the torch MPC controller on a nonlinear learned model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flinn.export import NumpyController
from flinn.export.numpy_mpc import NumpyMPCController, export_mpc_numpy
from flinn.feedback.mpc import MPCController
from flinn.models import FLNet, ModelConfig

pytest.importorskip("daqp")
torch.set_num_threads(1)


def random_model(seed: int = 0) -> FLNet:
    """An untrained float64 FLNet: a nonlinear phi, alpha and beta, fitted normalisers."""
    torch.manual_seed(seed)
    model = FLNet(
        2,
        0.05,
        ModelConfig(
            dtype="float64", alpha_hidden=(16,), beta_hidden=(16,), coupling_hidden=(16,), blocks=2
        ),
    )
    gen = torch.Generator().manual_seed(seed)
    x = 2.0 * torch.rand(200, 2, generator=gen, dtype=torch.float64) - 1.0
    u = torch.rand(200, generator=gen, dtype=torch.float64) - 0.5
    return model.from_data_statistics(x, u)


@pytest.mark.parametrize("input_model", ["tangent", "frozen"])
def test_the_numpy_runtime_runs_the_torch_controllers_law(tmp_path, input_model: str) -> None:  # noqa: ANN001
    model = random_model()
    ctrl = MPCController(
        model,
        0.5,
        np.diag([4.0, 1.0]),
        0.5,
        u_limits=0.3,
        x_limits={1: (-0.8, 0.8)},
        x_eq=[0.2, 0.0],
        period=0.1,
        input_model=input_model,
    )
    path = export_mpc_numpy(ctrl, tmp_path / "mpc.npz")
    runtime = NumpyMPCController.load(path)
    assert runtime.core.s.input_model == input_model
    # The same state sequence into both (a decaying, wobbling path in the training box).
    k = np.arange(24)[:, None, None]
    xs = np.array([[0.9, -0.4], [-0.6, 0.5]])[None] * 0.92**k + 0.05 * np.sin(0.7 * k)
    ctrl.reset(2)
    runtime.reset(2)
    active = 0
    for x in xs:
        u_torch, u_numpy = ctrl(x), runtime(x)
        assert np.allclose(u_numpy, u_torch, rtol=0, atol=1e-6)
        assert (runtime.last_step.fallback == ctrl.last_flags.fallback).all()
        active += int(ctrl.last_flags.saturated.sum())
    assert active > 0  # the limits were part of what agreed
    assert np.isfinite(runtime.last_step.u).all()


def test_a_linear_controller_reader_refuses_an_mpc_file(tmp_path) -> None:  # noqa: ANN001
    ctrl = MPCController(random_model(), 0.2, np.eye(2), 1.0, u_limits=1.0)
    path = export_mpc_numpy(ctrl, tmp_path / "mpc.npz")
    with pytest.raises(ValueError, match="is not a flinn numpy export"):
        NumpyController.load(path)
