"""First logs of a plant: ``multisine_data`` and ``flinn simulate --plant``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flinn.cli import main
from flinn.data import Dataset
from flinn.errors import PlantError
from flinn.plants import plant_from_spec
from flinn.plants.excitation import multisine_data
from flinn.simulate import simulate
from flinn.systems import C1
from flinn.systems.multi_input import TwoLinkArm

SPEC = f"{Path(__file__).with_name('my_plant.py')}:Pendulum"


class _Unbounded:
    """A free mass ``x'' = u`` with no known box and no input limit (exact ZOH steps)."""

    dt = 0.1
    state_box = ([-np.inf, -np.inf], [np.inf, np.inf])
    input_range = ([-np.inf], [np.inf])

    def reset(self, x0: np.ndarray) -> np.ndarray:
        self.x = np.array(x0, dtype=float)
        return self.x.copy()

    def step(self, u: np.ndarray) -> np.ndarray:
        p, v = self.x
        self.x = np.array([p + self.dt * v + self.dt**2 / 2 * u[0], v + self.dt * u[0]])
        return self.x.copy()


def test_starts_inputs_and_metadata_follow_the_plant() -> None:
    plant = plant_from_spec(SPEC)
    data = multisine_data(plant, trajectories=30, duration=1.0, seed=3, start_fraction=0.5)
    assert data.num_trajectories == 30 and data.dt == plant.dt
    assert data.x.shape == (30, 21, 2)
    assert np.all(np.abs(data.x[:, 0]) <= 0.5)  # the middle half of the box +-1
    assert np.all(np.abs(data.u) <= 2.0)  # clipped to the input range
    assert data.u.std() > 0.3  # excited: the default scale is half the half-width, 1
    assert data.metadata["generator"]["kind"] == "multi-sine on a plant"
    assert data.metadata["generator"]["amplitude"] == [1.0]
    # each run is the plant's own response: replay one through a fresh copy of the plant
    again = plant_from_spec(SPEC)
    x = again.reset(data.x[4, :1])
    for k in range(20):
        x = again.step(data.u[4, k].reshape(1, 1))
    np.testing.assert_allclose(x[0], data.x[4, -1], rtol=0, atol=1e-12)
    same = multisine_data(plant_from_spec(SPEC), trajectories=30, duration=1.0, seed=3)
    np.testing.assert_array_equal(same.x, data.x)  # seeded


def test_a_built_in_system_as_the_plant_matches_its_simulator() -> None:
    """On C1 the plant path logs what flinn's own simulator gives for the same inputs."""
    plant = plant_from_spec("system:c1", dt=0.01)
    data = multisine_data(plant, trajectories=3, duration=0.5, seed=1, amplitude=2.0)
    reference = simulate(C1(), data.x[:, 0], data.u, dt=0.01)  # read-only arrays
    np.testing.assert_allclose(data.x, reference.x_true, rtol=1e-9, atol=1e-9)


def test_two_inputs_are_excited_independently() -> None:
    plant = plant_from_spec("system:arm", dt=0.005)
    data = multisine_data(plant, trajectories=4, duration=0.2, seed=0, amplitude=1.0)
    assert data.u.shape == (4, 41, 2)
    assert not np.allclose(data.u[..., 0], data.u[..., 1])
    low, high = (np.asarray(side) for side in TwoLinkArm().initial_box)
    assert np.all(data.x[:, 0] >= low / 2) and np.all(data.x[:, 0] <= high / 2)


def test_unbounded_states_start_at_zero_and_an_unbounded_input_needs_an_amplitude() -> None:
    with pytest.raises(PlantError, match="unbounded input range: give the excitation's amp"):
        multisine_data(_Unbounded(), trajectories=2, duration=1.0)
    data = multisine_data(_Unbounded(), trajectories=2, duration=1.0, amplitude=0.5)
    np.testing.assert_array_equal(data.x[:, 0], 0.0)
    assert 0 < np.abs(data.u).max() < 10 * 0.5


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"trajectories": 0}, "trajectories must be >= 1"),
        ({"duration": 0.01}, "at least one period"),
        ({"duration": float("inf")}, "at least one period"),
        ({"start_fraction": 0.0}, "start_fraction must be in"),
        ({"amplitude": float("nan")}, "amplitude must be a positive number"),
        ({"trajectories": 10**12}, "over half of this machine's memory"),
    ],
)
def test_bad_settings_are_one_line(kwargs: dict, message: str) -> None:
    settings = {"trajectories": 2, "duration": 1.0, **kwargs}
    with pytest.raises(PlantError, match=message):
        multisine_data(plant_from_spec(SPEC), **settings)


def test_cli_logs_a_users_plant_and_trains_on_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = tmp_path / "logs.csv"
    simulate = ["simulate", "--plant", SPEC, "--trajectories", "6", "--duration", "1"]
    assert main([*simulate, "--seed", "2", "--out", str(logs)]) == 0
    assert "trajectories: 6" in capsys.readouterr().out
    data = Dataset.load(logs)
    assert data.x.shape == (6, 21, 2) and data.dt == pytest.approx(0.05)
    tiny = tmp_path / "tiny.toml"
    tiny.write_text("epochs = 1\nsteps_per_epoch = 2\nbatch_size = 4\nwindow = 5\ncurriculum = []")
    train = ["train", "--data", str(logs), "--config", str(tiny), "--out", str(tmp_path / "run")]
    assert main(train) == 0


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--system", "c1", "--amplitude", "1"], "--amplitude is for --plant"),
        (["--plant", SPEC, "--measurement-noise", "0.1"], "are for --system, not --plant"),
        (["--plant", SPEC, "--start-fraction", "2"], "--start-fraction must be at most 1"),
        (["--plant", SPEC, "--rate", "10"], "steps every 0.05 s but the model samples every 0.1"),
    ],
)
def test_cli_refuses_options_that_do_not_apply(
    extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["simulate", *extra, "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.npz").exists()
