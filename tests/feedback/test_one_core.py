"""One core for m inputs: poles in one representation, the model with its controller without
a global factory, one saturation rule, and a placement that does not converge refused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import flinn
import flinn.models.flnet as flnet_module
from flinn.errors import ControlError
from flinn.feedback import (
    AnalyticController,
    ControllableFLNet,
    LinearizingController,
    TrustRegion,
    input_bounds,
    place_gain,
)
from flinn.models import FLNet, ModelConfig
from flinn.systems import C1
from flinn.training import load_run
from flinn.training.checkpoint import save_checkpoint

DT = 0.01
SMALL = ModelConfig(dtype="float64", alpha_hidden=(4,), beta_hidden=(4,), coupling_hidden=(4,))


def test_poles_per_second_are_the_discrete_poles_exp_s_dt() -> None:
    model = flinn.FLNet(2, DT, SMALL)
    s = np.array([-3.0, -4.0])
    by_rate = model.controller(poles_per_second=s)
    by_pole = model.controller(poles=np.exp(s * DT))
    np.testing.assert_array_equal(by_rate.K, by_pole.K)
    np.testing.assert_array_equal(by_rate.K_i, by_pole.K_i)
    # The report holds both: continuous (with the integrator's -12 /s) and discrete.
    design = by_rate.describe()
    continuous = sorted(p[0] for p in design["poles_continuous"])
    np.testing.assert_allclose(continuous, [-12.0, -4.0, -3.0], atol=1e-8)
    discrete = sorted(p[0] for p in design["poles"])
    np.testing.assert_allclose(discrete, np.exp(np.array([-12.0, -4.0, -3.0]) * DT), atol=1e-10)
    exact = AnalyticController(C1(), DT, poles_per_second=s, integral=True)
    same = AnalyticController(C1(), DT, poles=np.exp(s * DT), integral=True)
    np.testing.assert_array_equal(exact.K, same.K)
    with pytest.raises(ControlError, match="not both"):
        model.controller(poles=np.exp(s * DT), poles_per_second=s)
    with pytest.raises(ControlError, match="dt must be|finite poles"):
        model.controller(poles_per_second=[-3.0, math.nan])


def test_the_model_layer_has_no_controller_and_no_factory() -> None:
    assert not hasattr(flnet_module, "set_controller_factory")
    assert not hasattr(flnet_module, "_controller_factory")
    bare = FLNet(2, DT, SMALL)
    assert not hasattr(bare, "controller")  # the network knows nothing of who wraps it
    ctrl = LinearizingController(bare, poles_per_second=[-3.0, -4.0])  # the wrapper spelling
    assert ctrl(np.zeros((3, 2))).shape == (3,)
    assert flinn.FLNet is ControllableFLNet and issubclass(ControllableFLNet, FLNet)


def test_loaded_models_have_their_controller(tmp_path: Path) -> None:
    path = save_checkpoint(tmp_path / "model.safetensors", FLNet(2, DT, SMALL))
    assert isinstance(flinn.load(path), ControllableFLNet)
    checkpoint = load_run(path)  # the training layer's loader, not the front door
    assert isinstance(checkpoint.model, ControllableFLNet)
    u = checkpoint.model.controller(poles_per_second=[-3.0, -4.0])(np.zeros((2, 2)))
    assert u.shape == (2,)


def test_input_bounds_one_rule_for_every_m() -> None:
    one = TrustRegion(np.zeros(2), np.ones(2), -2.0, 3.0)
    two = TrustRegion(np.zeros(2), np.ones(2), np.array([-1.0, -4.0]), np.array([1.0, 5.0]))

    def shown(bounds: tuple[np.ndarray, np.ndarray]) -> list[list[float]]:
        return [b.tolist() for b in bounds]

    assert shown(input_bounds(None, one)) == [[-2.0], [3.0]]
    assert shown(input_bounds(1.5, one)) == [[-1.5], [1.5]]
    assert shown(input_bounds((-1.0, 4.0), one)) == [[-1.0], [4.0]]  # one input: (lo, hi)
    assert shown(input_bounds([[-1.0], [4.0]], one)) == [[-1.0], [4.0]]
    assert shown(input_bounds(None, two)) == [[-1.0, -4.0], [1.0, 5.0]]
    assert shown(input_bounds((1.0, 3.0), two)) == [[-1.0, -3.0], [1.0, 3.0]]  # per input
    for bad, region in [(-1.0, one), ((4.0, -1.0), one), ((1.0,), one), ("x", two), (True, one)]:
        with pytest.raises(ControlError, match="u_limit"):
            input_bounds(bad, region)
    # The controller keeps the single-input public shapes.
    ctrl = flinn.FLNet(2, DT, SMALL).controller(u_limit=(-1.0, 4.0))
    assert ctrl.u_bounds == (-1.0, 4.0) and ctrl.describe()["u_bounds"] == [-1.0, 4.0]


def test_a_placement_that_does_not_converge_is_an_error() -> None:
    # A pair and poles on which SciPy's Tits-Yang iteration stops short of its tolerance
    # (found by a seeded search over random pairs; rounded to 6 digits, it still does).
    a = np.array(
        [
            [0.428701, -0.4781, -0.47879, -0.462475, 0.938214, 0.336449],
            [0.542434, 0.349769, 0.955302, 0.468478, -0.328963, -0.305234],
            [-0.798651, 0.715565, 1.496259, 0.478244, -0.215692, 1.239544],
            [-0.451452, -0.251138, 1.400036, 0.535279, -0.189785, 0.003565],
            [0.605376, -0.33892, 0.555653, 0.027391, -0.892936, 0.338608],
            [0.261697, -2.108214, -0.284385, 1.121405, 0.472075, 0.4268],
        ]
    )
    b = np.array(
        [
            [-0.888513, -1.058282],
            [-0.194954, 0.51856],
            [0.6871, -0.69632],
            [-1.047217, 1.401225],
            [1.200698, -1.053158],
            [1.471842, -0.454171],
        ]
    )
    poles = [0.88873, 0.806125, 0.763699, 0.888553, 0.671508, 0.762405]
    with pytest.raises(ControlError, match="did not converge") as info:
        place_gain((a, b), poles)
    assert "\n" not in str(info.value)
    # A decoupled design on two chains, each pole once per chain, converges and is placed.
    from flinn.brunovsky import block_brunovsky_zoh

    pair = block_brunovsky_zoh((2, 2), DT)
    k = place_gain(pair, [0.9, 0.9, 0.8, 0.8])
    closed = np.sort(np.linalg.eigvals(pair[0] + pair[1] @ k).real)
    np.testing.assert_allclose(closed, [0.8, 0.8, 0.9, 0.9], atol=1e-6)
