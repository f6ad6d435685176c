"""Simulated experiments: random initial states on the box, the paper's excitation, seeds."""

import numpy as np
import pytest

from flinn.generation import simulate_dataset, simulate_experiment
from flinn.signals import MultiSine
from flinn.systems import C1


def test_experiment_is_reproducible_and_uses_the_box():
    system = C1()
    exp = simulate_experiment(system, 6, 0.1, 1000.0, seed=5)
    sim, u = exp.simulation, exp.signal
    assert sim.x_true.shape == (6, 101, 2) and u.count == 6 and u.duration == pytest.approx(0.1)
    low, high = np.array(system.initial_box[0]), np.array(system.initial_box[1])
    assert (sim.x_true[:, 0] >= low - 1e-12).all() and (sim.x_true[:, 0] <= high + 1e-12).all()
    again_exp = simulate_experiment(system, 6, 0.1, 1000.0, seed=5)
    again, u2 = again_exp.simulation, again_exp.signal
    np.testing.assert_allclose(again.x_true, sim.x_true, rtol=0, atol=0)
    assert u2.to_metadata() == u.to_metadata()
    rebuilt = MultiSine.from_metadata(u.to_metadata())
    np.testing.assert_allclose(rebuilt.sample_at(sim.times).numpy(), sim.u, rtol=0, atol=1e-14)
    other = simulate_experiment(system, 6, 0.1, 1000.0, seed=6).simulation
    assert np.abs(other.x_true[:, 0] - sim.x_true[:, 0]).max() > 1e-3

    np.testing.assert_array_equal(exp.dataset.x, sim.x_measured)
    np.testing.assert_array_equal(simulate_dataset(system, 6, 0.1, 1000.0, seed=5).x, exp.dataset.x)


def test_zero_input_experiment_has_zero_inputs():
    exp = simulate_experiment(C1(), 3, 0.05, 1000.0, seed=2, zero_input=True)
    assert np.abs(exp.dataset.u).max() == 0.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rate": 0.0}, "rate"),
        ({"rate": -5.0}, "rate"),
        ({"duration": 0.1005}, "whole number of sampling periods"),
        ({"duration": 0.0}, "duration"),
        ({"trajectories": 0}, "trajectories"),
        ({"measurement_noise_var": -0.1}, "measurement_noise_var"),
        ({"process_noise_var": -0.1}, "process_noise_var"),
        ({"substeps": 0}, "substeps"),
    ],
)
def test_experiment_rejects_bad_arguments(kwargs, match):
    args = {"trajectories": 2, "duration": 0.1, "rate": 100.0} | kwargs
    with pytest.raises(ValueError, match=match):
        simulate_experiment(C1(), **args)
