"""``flinn train`` and ``flinn evaluate`` use what a run recorded (issue 21, items 2 and 5):
the recipe a --config lies over, the data its source.json names, a single-input output."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flinn.cli import main
from flinn.generation import simulate_dataset
from flinn.systems import C1
from flinn.training import load_config, load_run
from flinn.training.recipes import default_config

TINY = (
    "epochs = 2\nsteps_per_epoch = 2\nbatch_size = 8\nwindow = 5\ncurriculum = []\n"
    "validation_fraction = 0.34\n"
    "[model]\nalpha_hidden = [8]\nbeta_hidden = [8]\ncoupling_hidden = [8]\n"
)


@pytest.fixture(scope="module")
def c1_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "c1.csv"
    simulate_dataset(C1(), trajectories=4, duration=0.5, rate=200.0, seed=4).to_csv(path)
    return path


@pytest.fixture()
def tiny(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def test_train_lays_the_config_over_the_recipe_and_shows_l1(
    c1_csv: Path, tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    argv = [
        "train",
        "--data",
        str(c1_csv),
        "--system",
        "c1",
        "--config",
        str(tiny),
        "--no-control-model",
    ]
    assert main([*argv, "--out", str(run)]) == 0
    printed = capsys.readouterr()
    assert "config: the c1 recipe with epochs, " in printed.out and str(tiny) in printed.out
    saved = load_config(run / "config.toml")
    recipe = default_config("c1")
    assert saved.epochs == 2 and saved.learning_rate == recipe.learning_rate  # the recipe's
    assert saved.plateau_patience == recipe.plateau_patience != 15  # not TrainConfig's
    # The bar shows the prediction error L1, not the total that a2 / eps2 = 1 dominates.
    assert "l1=" in printed.err and "loss=" not in printed.err


def test_evaluate_baselines_find_a_csv_runs_training_data(
    c1_csv: Path, tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    assert main(["train", "--data", str(c1_csv), "--config", str(tiny), "--out", str(run)]) == 0
    assert not (run / "data.npz").exists()  # the user's file is named, not copied
    capsys.readouterr()
    out = tmp_path / "eval.json"
    argv = ["evaluate", "--model", str(run), "--data", str(c1_csv), "--baselines", "dmdc"]
    assert main([*argv, "--no-baseline", "--json", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"the peers train on {c1_csv.resolve()}" in err
    assert "dmdc" in json.loads(out.read_text())["peers"]
    # A run whose data moved asks for them in one line.
    moved = tmp_path / "moved.csv"
    c1_csv.rename(moved)
    try:
        argv = ["evaluate", "--model", str(run), "--data", str(moved), "--baselines", "dmdc"]
        assert main(argv) == 2
        assert "give --train-data" in capsys.readouterr().err
    finally:
        moved.rename(c1_csv)


def test_a_single_input_output_is_recorded_and_integrated(
    c1_csv: Path, tiny: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    argv = ["train", "--data", str(c1_csv), "--config", str(tiny), "--out", str(run)]
    assert main([*argv, "--outputs", "x2"]) == 0
    model = load_run(run).model
    assert model.config.outputs == (1,)
    ctrl = model.controller(poles=np.exp(np.array([-3.0, -4.0, -5.0]) * model.dt))
    assert ctrl.output == 1
    assert (
        model.controller(poles=np.exp(np.array([-3.0, -4.0, -5.0]) * model.dt), output=0).output
        == 0
    )


def test_a_loop_that_never_settles_prints_never_without_a_unit() -> None:
    from flinn.cli.control import _control_line

    metrics = {
        "settled_fraction": 0.5,
        "settling_time_median_s": 1.25,
        "settling_time_max_s": None,
        "offset_max": 0.002,
        "peak_u_max": 3.0,
    }
    assert _control_line(metrics) == (
        "settled 50%, settling median 1.25 s / max never, offset 0.002 box, peak |u| 3"
    )
