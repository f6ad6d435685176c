"""The identification round on plants flinn does not simulate itself, end to end on a tiny
budget: a user's Python plant through ``--plant``, and hardware through files (``flinn
export --dither-rms``, a CSV log, ``flinn train --init``)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from flinn.cli import main
from flinn.data import Dataset
from flinn.dither import dither_schedule
from flinn.export import NumpyController
from flinn.plants import open_loop_data, plant_from_spec

TINY = (
    "epochs = 2\nsteps_per_epoch = 2\nbatch_size = 8\nwindow = 5\n"
    "curriculum = []\nvalidation_fraction = 0.34\n"
    "[model]\nalpha_hidden = [8]\nbeta_hidden = [8]\ncoupling_hidden = [8]\n"
)


@pytest.fixture(scope="module")
def spec() -> str:
    """The user's plant: one loop of a damped pendulum in a file of its own."""
    return f"{Path(__file__).with_name('my_plant.py')}:Pendulum"


@pytest.fixture(scope="module")
def run(spec: str, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny model trained on open-loop logs of the user's plant (a CSV, as a user has)."""
    folder = tmp_path_factory.mktemp("runs")
    rng = np.random.default_rng(0)
    logs = open_loop_data(
        plant_from_spec(spec), rng.uniform(-0.5, 0.5, (4, 2)), rng.uniform(-1, 1, (4, 21))
    )
    logs.to_csv(folder / "logs.csv")
    (folder / "tiny.toml").write_text(TINY)
    train = ["train", "--data", str(folder / "logs.csv"), "--config", str(folder / "tiny.toml")]
    assert main([*train, "--out", str(folder / "run")]) == 0
    return folder / "run"


def test_collect_train_init_and_control_on_a_users_plant(
    spec: str, run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    closed = tmp_path / "closed.npz"
    collect = ["collect", "--model", str(run), "--plant", spec, "--targets", "0", "0.2"]
    assert main([*collect, "--runs", "2", "--duration", "0.5", "--out", str(closed)]) == 0
    data = Dataset.load(closed)
    assert data.num_trajectories == 2 and data.x.shape == (2, 11, 2)
    assert data.metadata["generator"]["plant"].endswith("my_plant.py:Pendulum")
    tuned = tmp_path / "run-r1"
    init = ["train", "--init", str(run), "--data", str(closed), "--epochs", "1"]
    assert main([*init, "--out", str(tuned)]) == 0
    report = tmp_path / "control.json"
    control = ["control", "--model", str(tuned), "--plant", spec, "--starts", "3"]
    assert main([*control, "--duration", "0.5", "--json", str(report)]) == 0
    assert "no known model, so no analytic law to compare with" in capsys.readouterr().out
    result = json.loads(report.read_text())
    assert set(result["scenarios"]) == {"origin"}
    # The learned law, beside the data-only sindyc-fl where pysindy fits one (else a note).
    rows = set(result["scenarios"]["origin"])
    assert {"x_target", "learned"} <= rows <= {"x_target", "learned", "sindyc-fl"}
    assert "sindyc-fl" in rows or any("sindyc-fl" in note for note in result["notes"])
    assert result["box_width"] == [2.0, 2.0]  # the plant's own state box


def test_mpc_on_a_users_plant_without_a_model(
    spec: str, run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("daqp")
    report = tmp_path / "mpc.json"
    mpc = ["control", "--model", str(run), "--plant", spec, "--mpc", "0.5", "--starts", "2"]
    weights = ["--lqr", "10", "1", "0.1", "--u-limit", "1", "--x-limit", "omega", "0.8"]
    assert main([*mpc, *weights, "--duration", "0.5", "--json", str(report)]) == 0
    out = capsys.readouterr().out
    assert "no known model, so no nonlinear MPC" in out
    result = json.loads(report.read_text())
    assert {"mpc", "linear", "koopman"} <= set(result) and "nmpc" not in result
    assert "u_eq = " in result["notes"][0]
    for name in ("mpc", "linear", "koopman"):
        assert result[name]["u_violation_max"] == 0.0  # |u| <= 1 held by every controller
        assert result[name]["cost_mean"] > 0
    assert result["command"].startswith("flinn control --model")


def test_hardware_round_trip_through_files(spec: str, run: Path, tmp_path: Path) -> None:
    ctrl_file = tmp_path / "controller.npz"
    export = ["export", "--model", str(run), "--format", "numpy", "--poles", "-3", "-4"]
    dither = ["--dither-rms", "0.3", "--dither-runs", "2", "--dither-duration", "0.5"]
    assert main([*export, *dither, "--out", str(ctrl_file)]) == 0
    schedule = np.genfromtxt(tmp_path / "controller.dither.csv", delimiter=",", names=True)
    assert schedule.dtype.names == ("run", "k", "t", "d")
    assert len(schedule) == 2 * 11
    # The same dither as flinn collect's for that seed.
    expected = dither_schedule(0, 2, np.arange(11) * 0.05, 0.3)[..., 0]
    np.testing.assert_allclose(schedule["d"].reshape(2, 11), expected, rtol=0, atol=1e-15)

    # "Hardware": the user's own loop, with nothing of flinn but the exported file.
    ctrl = NumpyController.load(ctrl_file)
    rig = plant_from_spec(spec)
    log = tmp_path / "rig.csv"
    with log.open("w", newline="") as handle:
        out = csv.writer(handle)
        out.writerow(["trajectory", "t", "theta", "omega", "u"])
        for r, x0 in enumerate([[0.3, 0.0], [-0.2, 0.1]]):
            x, q = rig.reset(np.array([x0])), np.zeros(1)
            for k in range(11):
                u, q, *_ = ctrl.step(x, q)
                d = schedule["d"][(schedule["run"] == r) & (schedule["k"] == k)]
                applied = np.clip(u + d, ctrl.lo, ctrl.hi)
                out.writerow([r, k * 0.05, *x[0], applied[0]])
                x = rig.step(applied[:, None])
    assert (
        main(
            [
                "train",
                "--init",
                str(run),
                "--data",
                str(log),
                "--epochs",
                "1",
                "--out",
                str(tmp_path / "run-hw"),
            ]
        )
        == 0
    )
    assert (tmp_path / "run-hw" / "source.json").exists()


def test_export_refuses_to_overwrite_a_dither_file_before_writing_anything(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "c.dither.csv").write_text("mine\n")
    export = ["export", "--model", str(run), "--format", "numpy", "--poles", "-3", "-4"]
    assert main([*export, "--dither-rms", "0.3", "--out", str(tmp_path / "c.npz")]) == 2
    err = capsys.readouterr().err
    assert "c.dither.csv already exists" in err and err.count("\n") == 1
    assert not (tmp_path / "c.npz").exists()
    assert (tmp_path / "c.dither.csv").read_text() == "mine\n"
