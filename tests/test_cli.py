"""The command line, called as a user would: main([...]) with real files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flinn.cli import main
from flinn.data import Dataset


@pytest.fixture(scope="module")
def c1_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "c1.npz"
    assert (
        main(
            [
                "simulate",
                "--system",
                "c1",
                "--trajectories",
                "3",
                "--duration",
                "0.5",
                "--rate",
                "200",
                "--seed",
                "4",
                "--out",
                str(path),
            ]
        )
        == 0
    )
    return path


def test_systems_lists_the_paper_systems(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["systems"]) == 0
    out = capsys.readouterr().out
    for name in ("c1", "c2", "c3"):
        assert name in out
    assert "30 x 2 s at 1000 Hz" in out


def test_simulate_writes_npz_and_csv(c1_file: Path, tmp_path: Path) -> None:
    data = Dataset.load(c1_file)
    assert (data.num_trajectories, data.x.shape[1], data.dt) == (3, 101, 0.005)
    assert data.system == "c1" and "excitation" in data.metadata
    csv = tmp_path / "c1.csv"
    assert (
        main(
            [
                "simulate",
                "--system",
                "c1",
                "--trajectories",
                "3",
                "--duration",
                "0.5",
                "--rate",
                "200",
                "--seed",
                "4",
                "--out",
                str(csv),
            ]
        )
        == 0
    )
    assert np.array_equal(Dataset.load(csv).x, data.x)


def test_baseline_table_and_json(
    c1_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "b.json"
    assert (
        main(["baseline", "--data", str(c1_file), "--json", str(out), "--horizons", "0.1", "0.5"])
        == 0
    )
    payload = json.loads(out.read_text())
    assert payload["system"] == "c1" and payload["state_names"] == ["x1", "x2"]
    assert payload["horizons"] == [0.1, 0.5]
    mean = np.array(payload["analytic"]["mean_abs_error"])
    assert mean.shape == (2, 2) and np.all(mean > 0)
    assert "paper's uncertain model" in capsys.readouterr().out
    exact = tmp_path / "e.json"
    assert main(["baseline", "--data", str(c1_file), "--json", str(exact), "--exact"]) == 0
    exact_mean = np.array(json.loads(exact.read_text())["analytic"]["mean_abs_error"])
    assert np.all(exact_mean < 1e-4)  # the exact model tracks the data
    assert np.all(exact_mean[-1] < mean[-1] / 100)


def test_train_predict_evaluate(
    c1_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(
        "epochs = 2\nsteps_per_epoch = 2\nbatch_size = 8\nwindow = 5\n"
        "curriculum = []\nvalidation_fraction = 0.34\n"
        "[model]\nalpha_hidden = [8]\nbeta_hidden = [8]\ncoupling_hidden = [8]\n"
    )
    run = tmp_path / "run"
    assert main(["train", "--data", str(c1_file), "--config", str(config), "--out", str(run)]) == 0
    assert (run / "best.safetensors").is_file() and (run / "config.toml").is_file()
    pred = tmp_path / "pred.npz"
    assert main(["predict", "--model", str(run), "--data", str(c1_file), "--out", str(pred)]) == 0
    predicted = Dataset.load(pred)
    assert predicted.x.shape == Dataset.load(c1_file).x.shape
    # Its data lies mostly inside the training domain (the validation trajectories can leave
    # the box of the training ones); the same states doubled lie far more outside it.
    domain = predicted.metadata["out_of_domain"]
    assert domain["known"] and domain["samples_fraction"] < 0.5
    assert "outside the model's training domain:" in capsys.readouterr().out
    data = Dataset.load(c1_file)
    far = tmp_path / "far.npz"
    Dataset(2.0 * data.x, data.u, data.dt, data.system, data.state_names).save(far)
    again = ["predict", "--model", str(run), "--data", str(far), "--out", str(pred)]
    assert main(again) == 2  # pred.npz exists: replaced only with --force
    assert main([*again, "--force"]) == 0
    far_fraction = Dataset.load(pred).metadata["out_of_domain"]["samples_fraction"]
    assert far_fraction > domain["samples_fraction"] + 0.2
    report = tmp_path / "eval.json"
    assert (
        main(["evaluate", "--model", str(run), "--data", str(c1_file), "--json", str(report)]) == 0
    )
    payload = json.loads(report.read_text())
    for key in ("system", "state_names", "horizons", "analytic", "learned"):
        assert key in payload
    assert np.array(payload["learned"]["mean_abs_error"]).shape == (2, 2)  # 0.1 and 0.5 s
    assert main(["train", "--data", str(c1_file), "--config", str(config), "--out", str(run)]) == 2
    assert "already holds a training run" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "--system", "c9", "--out", "x.npz"], "unknown system 'c9'"),
        (["simulate", "--system", "c1", "--out", "x.txt"], "must end in .npz, .csv"),
        (["baseline", "--data", "missing.npz"], "missing.npz"),
        (["train"], "give --data"),
        (["evaluate", "--model", "nowhere", "--data", "missing.npz"], "nowhere"),
        (["train", "--resume", "nowhere"], "nowhere"),
    ],
)
def test_user_errors_are_one_line(
    argv: list[str],
    message: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and err.startswith("flinn: error:")
    assert "Traceback" not in err and len(err.splitlines()) == 1


def test_a_dataset_for_another_model_is_refused(
    c1_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tmp_path / "c2.npz"
    assert (
        main(
            [
                "simulate",
                "--system",
                "c2",
                "--trajectories",
                "2",
                "--duration",
                "0.2",
                "--rate",
                "200",
                "--out",
                str(other),
            ]
        )
        == 0
    )
    config = tmp_path / "tiny.toml"
    config.write_text(
        "epochs = 1\nsteps_per_epoch = 1\nbatch_size = 4\nwindow = 3\n"
        "curriculum = []\n[model]\ncoupling_hidden = [4]\n"
    )
    run = tmp_path / "run"
    assert main(["train", "--data", str(c1_file), "--config", str(config), "--out", str(run)]) == 0
    capsys.readouterr()
    assert (
        main(
            ["predict", "--model", str(run), "--data", str(other), "--out", str(tmp_path / "p.npz")]
        )
        == 2
    )
    assert "3 states but the model expects 2" in capsys.readouterr().err
