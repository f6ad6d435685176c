"""A user's plant from a Python file: loaded in one line or refused in one line, and the whole
identification round on it (open-loop logs, train, collect, train --init, control)."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from flinn.cli import main
from flinn.data import Dataset
from flinn.errors import PlantError
from flinn.plants import load_plant_file, open_loop_data, plant_from_spec

#: One loop of a damped pendulum, written as a user would: numpy, no flinn import.
PLANT = '''
import numpy as np


class Pendulum:
    """theta'' = -sin(theta) - 0.2 theta' + u, forward Euler with 10 substeps per period."""

    dt = 0.05
    state_names = ("theta", "omega")
    state_box = ([-1.0, -1.0], [1.0, 1.0])
    input_range = ([-2.0], [2.0])

    def reset(self, x0):
        self.x = np.array(x0, dtype=float)
        return self.x.copy()

    def step(self, u):
        u = float(np.clip(u[0], -2.0, 2.0))
        for _ in range(10):
            th, om = self.x
            self.x = self.x + 0.005 * np.array([om, -np.sin(th) - 0.2 * om + u])
        return self.x.copy()


class Batched(Pendulum):
    batched = True

    def step(self, u):
        th, om = self.x[:, 0], self.x[:, 1]
        self.x = np.stack([th + 0.05 * om, om + 0.05 * (-np.sin(th) - 0.2 * om + u[:, 0])], 1)
        return self.x.copy()


def broken():
    return object()
'''

TINY = (
    "epochs = 2\nsteps_per_epoch = 2\nbatch_size = 8\nwindow = 5\n"
    "curriculum = []\nvalidation_fraction = 0.34\n"
    "[model]\nalpha_hidden = [8]\nbeta_hidden = [8]\ncoupling_hidden = [8]\n"
)


@pytest.fixture(scope="module")
def plant_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("user") / "my_plant.py"
    path.write_text(textwrap.dedent(PLANT))
    return path


def test_a_one_loop_class_runs_one_copy_per_row(plant_file: Path) -> None:
    plant = plant_from_spec(f"{plant_file}:Pendulum", dt=0.05)
    assert (plant.n, plant.m, plant.state_names) == (2, 1, ("theta", "omega"))
    x0 = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(plant.reset(x0), x0)
    x1 = plant.step(np.array([[0.0], [0.0], [1.0]]))
    # Gravity pulls the first two back symmetrically; the torque turns the third.
    assert x1[0, 1] < 0 < x1[1, 1]
    assert x1[0, 1] == pytest.approx(-x1[1, 1], abs=1e-15)
    assert x1[2, 1] == pytest.approx(0.05, rel=0.02)  # u dt, less damping
    assert len(plant.plant.loops) == 3


def test_a_batched_class_is_used_as_it_is(plant_file: Path) -> None:
    plant = load_plant_file(plant_file, "Batched")
    assert getattr(plant, "batched", False) is True
    one = plant_from_spec(f"{plant_file}:Pendulum")
    x0 = np.array([[0.3, 0.1]])
    plant.reset(x0)
    one.reset(x0)
    # Euler with one step against ten: the same period to O(dt^2).
    np.testing.assert_allclose(plant.step(np.ones((1, 1))), one.step(np.ones((1, 1))), atol=2e-3)


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("Missing", "defines no 'Missing'"),
        ("np", "a module, not a class or a factory"),
        ("broken", "has no reset, step, dt, state_box, input_range"),
        ("not-a-name", "is not a Python name"),
    ],
)
def test_a_bad_name_is_one_line(plant_file: Path, name: str, message: str) -> None:
    with pytest.raises(PlantError, match=message) as info:
        load_plant_file(plant_file, name)
    assert "\n" not in str(info.value)


def test_a_file_that_fails_to_import_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy as np\nraise RuntimeError('no rig attached\\non COM3')\n")
    with pytest.raises(PlantError, match="importing it raised RuntimeError: no rig attached on"):
        load_plant_file(bad, "Plant")


def test_a_plant_at_another_period_is_refused(plant_file: Path) -> None:
    with pytest.raises(PlantError, match=r"steps every 0.05 s but the model samples every 0.1"):
        plant_from_spec(f"{plant_file}:Pendulum", dt=0.1)


def test_the_identification_round_on_a_users_plant(
    plant_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = f"{plant_file}:Pendulum"
    rng = np.random.default_rng(0)
    logs = open_loop_data(
        plant_from_spec(spec), rng.uniform(-0.5, 0.5, (4, 2)), rng.uniform(-1, 1, (4, 21))
    )
    logs.to_csv(tmp_path / "logs.csv")
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    run, tuned = tmp_path / "run", tmp_path / "run-r1"
    train = ["train", "--data", str(tmp_path / "logs.csv"), "--config", str(config)]
    assert main([*train, "--out", str(run)]) == 0
    closed = tmp_path / "closed.npz"
    collect = ["collect", "--model", str(run), "--plant", spec, "--targets", "0", "0.2"]
    assert main([*collect, "--runs", "2", "--duration", "0.5", "--out", str(closed)]) == 0
    data = Dataset.load(closed)
    assert data.num_trajectories == 2 and data.x.shape == (2, 11, 2)
    assert data.metadata["generator"]["plant"].endswith("my_plant.py:Pendulum")
    init = ["train", "--init", str(run), "--data", str(closed), "--epochs", "1"]
    assert main([*init, "--out", str(tuned)]) == 0
    report = tmp_path / "control.json"
    control = ["control", "--model", str(tuned), "--plant", spec, "--starts", "3"]
    assert main([*control, "--duration", "0.5", "--json", str(report)]) == 0
    out = capsys.readouterr().out
    assert "no known model, so no analytic law to compare with" in out
    result = json.loads(report.read_text())
    assert set(result["scenarios"]) == {"origin"}
    assert set(result["scenarios"]["origin"]) == {"x_target", "learned"}
    assert result["box_width"] == [2.0, 2.0]  # the plant's own state box
