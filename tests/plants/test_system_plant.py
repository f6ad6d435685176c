"""A built-in system as a plant is the system: the same loops, the same analytic laws."""

from __future__ import annotations

import numpy as np
import torch

from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.evaluation.control_benchmark import BenchmarkConfig, run_control_benchmark
from flinn.plants import SystemPlant, plant_from_spec
from flinn.simulate import rk4
from flinn.systems import C1


def test_a_step_is_one_held_period_of_rk4() -> None:
    plant = SystemPlant(C1(), dt=0.01, substeps=5)
    x0 = np.array([[0.5, -0.2], [1.0, 0.3]])
    u = np.array([[0.7], [-1.2]])
    plant.reset(x0)
    held = torch.as_tensor(u[:, 0])
    expected = rk4(C1(), torch.as_tensor(x0), lambda t: held, 0.01, 1, 5)[:, 1].numpy()
    np.testing.assert_allclose(plant.step(u), expected, rtol=0, atol=1e-15)


def test_a_row_that_blows_up_is_nan_and_the_others_go_on() -> None:
    plant = SystemPlant(C1(), dt=0.01)
    plant.reset(np.array([[0.5, -0.2], [np.nan, 0.0]]))
    x = plant.step(np.zeros((2, 1)))
    assert np.isfinite(x[0]).all() and np.isnan(x[1]).all()


def test_system_spec_runs_the_analytic_laws_like_the_system() -> None:
    config = BenchmarkConfig(duration=0.2, starts=3, tracking=False, dt=0.01)
    direct = run_control_benchmark(None, C1(), config).to_dict()
    spec = run_control_benchmark(None, plant_from_spec("system:c1", dt=0.01), config).to_dict()
    assert direct == spec
    assert set(direct["scenarios"]["origin"]) >= {"analytic_exact", "analytic_wrong"}


def test_the_closed_loop_on_a_plant_equals_the_closed_loop_on_its_system() -> None:
    def law(x: torch.Tensor) -> torch.Tensor:
        return -2.0 * x[:, 0] - x[:, 1]

    x0 = np.array([[0.5, -0.2], [1.0, 0.3]])
    a = simulate_closed_loop(C1(), law, x0, 0.2, dt=0.01)
    b = simulate_closed_loop(plant_from_spec("c1", dt=0.01), law, x0, 0.2, dt=0.01)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
