"""The model and controller every export test exports: a C1 model moved off its start."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import pytest
import torch

from flinn import FLNet  # the model flinn hands out: the network with .controller
from flinn.feedback import poles_from_continuous
from flinn.generation import simulate_dataset
from flinn.models import ModelConfig
from flinn.systems import C1


def _model(dtype: str = "float32", **config: object) -> FLNet:
    data = simulate_dataset(C1(), trajectories=4, duration=0.2, rate=1000.0, seed=0)
    torch.manual_seed(0)  # before the model: its initial weights draw from torch's RNG too
    model = FLNet(2, data.dt, ModelConfig(dtype=dtype, **config))
    with torch.no_grad():  # not the identity-like start: every part of the law matters
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    model.from_data_statistics(torch.tensor(data.x), torch.tensor(data.u))
    return model.eval()


def _controller(model: FLNet, u_limit: float = 50.0):  # noqa: ANN202
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # x_eq may lie outside the tiny training box
        return model.controller(
            poles=poles_from_continuous([-3.0, -4.0], model.dt), u_limit=u_limit
        )


@pytest.fixture
def make_model() -> Callable[..., FLNet]:
    """``make_model(dtype="float32", **model_config)``: a two-state model of C1 data."""
    return _model


@pytest.fixture
def make_controller() -> Callable[..., object]:
    """``make_controller(model, u_limit=50.0)``: its regulator, poles -3 and -4 /s."""
    return _controller
