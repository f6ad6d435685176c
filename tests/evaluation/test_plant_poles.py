"""The loop a controller closes on the true plant, linearized: its poles against the design."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flinn.errors import ControlError
from flinn.evaluation.control_targets import equilibrium_at
from flinn.evaluation.plant_poles import plant_loop_poles
from flinn.feedback import AnalyticController, poles_from_continuous
from flinn.systems import C1, C3

torch.set_num_threads(1)

DT = 1e-3
POLES = poles_from_continuous([-3.0, -4.0], DT)


def _continuous(ctrl: AnalyticController) -> np.ndarray:
    return np.sort_complex(np.log(np.atleast_1d(ctrl.poles).astype(complex)) / DT)


@pytest.mark.parametrize("integral", [False, True])
@pytest.mark.parametrize("x1", [0.0, 2.0])
def test_exact_linearization_has_its_designed_poles_on_the_plant(integral: bool, x1: float) -> None:
    """The exact model's law makes the plant the designed linear loop near x_eq (within the
    hold's O(dt) effect away from the origin), with the integrator and without."""
    x_eq = np.zeros(2) if x1 == 0 else equilibrium_at(C1(), x1)[0]
    ctrl = AnalyticController(C1(), DT, poles=POLES, x_eq=x_eq, integral=integral)
    on_plant = np.sort_complex(plant_loop_poles(C1(), ctrl, x_eq))
    assert on_plant.shape == (3 if integral else 2,)
    np.testing.assert_allclose(on_plant, _continuous(ctrl), atol=0.05)


def test_a_wrong_model_moves_the_poles_and_leaves_the_integrator_alone() -> None:
    """A model whose linear x1 term is off by 1 /s misses its design on the plant; the
    linearization evaluates the law without advancing the controller's integrator."""
    wrong = AnalyticController(C1(d2=1.0), DT, poles=POLES, integral=True)
    wrong.reset(1)
    wrong(np.array([[0.5, -0.2]]))
    q = wrong.integrator
    on_plant = np.sort_complex(plant_loop_poles(C1(), wrong, np.zeros(2)))
    assert np.abs(on_plant - _continuous(wrong)).max() > 0.3
    np.testing.assert_array_equal(wrong.integrator, q)


def test_refusals() -> None:
    ctrl = AnalyticController(C1(), DT, poles=POLES)
    with pytest.raises(ControlError, match="not an equilibrium"):
        plant_loop_poles(C1(), ctrl, np.array([1.0, 0.0]))
    # C3's Coulomb friction jumps at rest (x4 = 0): its loop there has no linearization.
    c3 = C3()
    poles = poles_from_continuous([-4.0, -5.0, -6.0, -7.0], 5e-3)
    at_rest = AnalyticController(c3, 5e-3, poles=poles)
    with pytest.raises(ControlError, match="the plant is not differentiable"):
        plant_loop_poles(c3, at_rest, np.zeros(4))
