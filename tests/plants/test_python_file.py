"""A user's plant from a Python file: loaded, or refused in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flinn.errors import PlantError
from flinn.plants import load_plant_file, plant_from_spec

#: A user's plant file: one loop of a damped pendulum and a batched one, no flinn import.
PLANT_FILE = Path(__file__).with_name("my_plant.py")


@pytest.fixture
def plant_file() -> Path:
    return PLANT_FILE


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
