"""The command line guards what the user gave it: state columns matched by name, no output
over an input, ``--system`` that must fit ``--data``, and a refused resume that keeps the
run's files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flinn.cli import main
from flinn.data import Dataset
from flinn.generation import simulate_dataset
from flinn.systems import C1

TINY = (
    "epochs = 2\nsteps_per_epoch = 2\nbatch_size = 8\nwindow = 5\n"
    "curriculum = []\nvalidation_fraction = 0.34\n"
    "[model]\nalpha_hidden = [8]\nbeta_hidden = [8]\ncoupling_hidden = [8]\n"
)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """C1 logs with named states, as a user's CSV (no system recorded)."""
    data = simulate_dataset(C1(), trajectories=3, duration=0.5, rate=200.0, seed=4)
    path = tmp_path_factory.mktemp("logs") / "logs.csv"
    Dataset(data.x, data.u, data.dt, state_names=("angle", "rate")).to_csv(path)
    return path


@pytest.fixture(scope="module")
def run(logs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("runs")
    config = folder / "tiny.toml"
    config.write_text(TINY)
    out = folder / "run"
    assert main(["train", "--data", str(logs), "--config", str(config), "--out", str(out)]) == 0
    return out


def _write_swapped(logs: Path, path: Path, names: tuple[str, str]) -> None:
    data = Dataset.load(logs)
    Dataset(data.x[..., ::-1], data.u, data.dt, state_names=names).to_csv(path)


def test_state_columns_in_another_order_are_matched_by_name(
    run: Path, logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    swapped = tmp_path / "swapped.csv"
    _write_swapped(logs, swapped, ("rate", "angle"))  # the same data, columns swapped
    reports = []
    for data in (logs, swapped):
        out = tmp_path / f"{data.stem}.json"
        assert main(["evaluate", "--model", str(run), "--data", str(data), "--json", str(out)]) == 0
        reports.append(json.loads(out.read_text()))
    assert "put in the model's order: angle, rate" in capsys.readouterr().err
    assert reports[1]["state_names"] == ["angle", "rate"]
    np.testing.assert_allclose(
        reports[1]["learned"]["mean_abs_error"], reports[0]["learned"]["mean_abs_error"]
    )
    pred = tmp_path / "pred.npz"
    assert main(["predict", "--model", str(run), "--data", str(swapped), "--out", str(pred)]) == 0
    assert Dataset.load(pred).state_names == ("angle", "rate")


def test_other_state_names_are_used_by_position_with_a_warning(
    run: Path, logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tmp_path / "other.csv"
    data = Dataset.load(logs)
    Dataset(data.x, data.u, data.dt, state_names=("a", "b")).to_csv(other)
    pred = tmp_path / "pred.npz"
    assert main(["predict", "--model", str(run), "--data", str(other), "--out", str(pred)]) == 0
    assert "warning: the data's states (a, b) are not the model's" in capsys.readouterr().err


def test_predict_refuses_to_write_over_its_inputs(
    run: Path, logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "copy.csv"
    copy.write_bytes(logs.read_bytes())
    before = copy.read_bytes()
    for out in (copy, run / "best.safetensors", run / "summary.json"):
        kept = out.read_bytes()
        argv = ["predict", "--model", str(run), "--data", str(copy), "--out", str(out)]
        assert main(argv) == 2
        assert "would overwrite" in capsys.readouterr().err
        assert out.read_bytes() == kept
    assert copy.read_bytes() == before
    assert main(["predict", "--model", str(run), "--data", str(copy), "--out", str(tmp_path)]) == 2
    assert "is a folder: give the name of the file" in capsys.readouterr().err
    new = run / "predictions.npz"  # a new file in the run folder is fine
    assert main(["predict", "--model", str(run), "--data", str(copy), "--out", str(new)]) == 0


def test_system_must_fit_the_data(
    logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    recorded = tmp_path / "c1.npz"
    data = Dataset.load(logs)
    Dataset(data.x, data.u, data.dt, system="c1").save(recorded)
    argv = ["train", "--data", str(recorded), "--config", str(config)]
    assert main([*argv, "--system", "c3", "--out", str(tmp_path / "a")]) == 2
    assert "logged on system 'c1', not 'c3'" in capsys.readouterr().err
    assert main([*argv, "--system", "c2", "--out", str(tmp_path / "b")]) == 2  # n = 3
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    out = tmp_path / "c"
    assert (
        main([*argv, "--system", "c1", "--out", str(out), "--no-control-model"]) == 0
    )  # the logs' own system
    assert json.loads((out / "source.json").read_text())["system"] == "c1"


def test_a_refused_resume_keeps_the_finished_runs_summary(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "run"
    copy.mkdir()
    for f in run.iterdir():
        if f.is_file():
            (copy / f.name).write_bytes(f.read_bytes())
    summary = (copy / "summary.json").read_bytes()
    last = copy / "last.safetensors"
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    assert main(["train", "--resume", str(copy)]) == 2
    assert "flinn: error:" in capsys.readouterr().err
    assert (copy / "summary.json").read_bytes() == summary


def test_resume_refuses_settings_it_would_ignore(
    run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    summary = (run / "summary.json").read_bytes()
    assert main(["train", "--resume", str(run), "--epochs", "8", "--seed", "9"]) == 2
    err = capsys.readouterr().err
    assert "--epochs, --seed would be ignored" in err and "use --init" in err
    assert (run / "summary.json").read_bytes() == summary


def test_commands_refuse_a_negative_seed_a_nan_target_and_another_systems_model(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.npz"
    with pytest.raises(SystemExit) as info:  # argparse: usage and one error line, exit 2
        main(
            ["simulate", "--system", "c1", "--trajectories", "2", "--seed", "-5", "--out", str(out)]
        )
    assert info.value.code == 2 and "--seed: must be an integer from 0" in capsys.readouterr().err
    argv = ["simulate", "--system", "c1", "--trajectories", "2", "--duration", "0.1"]
    assert main([*argv, "--rate", "1e9", "--out", str(out)]) == 2  # 2e8 samples
    assert "over half of this machine's" in capsys.readouterr().err and not out.exists()
    collect = ["collect", "--model", str(run), "--system", "c1", "--runs", "1"]
    assert main([*collect, "--targets", "nan", "--duration", "0.1", "--out", str(out)]) == 2
    assert "targets must be finite numbers" in capsys.readouterr().err
    assert main(["control", "--model", str(run), "--system", "c2", "--starts", "1"]) == 2
    assert "the model has 2 states but c2 has 3" in capsys.readouterr().err


# ----- issue 25: writers, extreme numbers, silent input --------------------------------------


def _digests(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def test_no_command_writes_onto_a_runs_files(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    kept = _digests(run)
    poles = ["--poles", "-3", "-4"]
    short = ["--starts", "1", "--duration", "0.05", "--no-tracking"]
    attempts = [
        [
            "export",
            "--model",
            str(run),
            "--format",
            "numpy",
            *poles,
            "--out",
            str(run / "best.safetensors"),
        ],
        [
            "export",
            "--model",
            str(run / "last.safetensors"),
            "--format",
            "c",
            *poles,
            "--out",
            str(run / "last.safetensors"),
        ],
        [
            "control",
            "--model",
            str(run),
            "--system",
            "c1",
            *short,
            "--json",
            str(run / "config.toml"),
        ],
        [
            "evaluate",
            "--model",
            str(run),
            "--data",
            str(tmp_path / "d.npz"),
            "--json",
            str(run / "summary.json"),
        ],
        [
            "collect",
            "--model",
            str(run),
            "--system",
            "c1",
            "--targets",
            "0",
            "--runs",
            "1",
            "--out",
            str(run / "data.npz"),
        ],
        [
            "simulate",
            "--system",
            "c1",
            "--trajectories",
            "1",
            "--duration",
            "0.05",
            "--out",
            str(run / "data.npz"),
        ],
    ]
    simulate_dataset(C1(), trajectories=1, duration=0.05, rate=200.0).save(tmp_path / "d.npz")
    for argv in attempts:
        for force in ([], ["--force"]):
            assert main([*argv, *force]) == 2, argv
            err = capsys.readouterr().err
            assert err.count("flinn: error:") == 1 and ("overwrite" in err or "training run" in err)
    assert _digests(run) == kept and not (run / "data.npz").exists()


def test_an_existing_file_is_replaced_only_with_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mine = tmp_path / "mine.npz"
    mine.write_bytes(b"my own file")
    argv = ["simulate", "--system", "c1", "--trajectories", "1", "--duration", "0.05"]
    assert main([*argv, "--out", str(mine)]) == 2
    assert "already exists" in capsys.readouterr().err and mine.read_bytes() == b"my own file"
    assert main([*argv, "--out", str(mine), "--force"]) == 0
    assert Dataset.load(mine).num_trajectories == 1


def _exit_code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse: usage and one error line
        return int(exc.code)


def test_extreme_numbers_are_one_line_errors(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "d.npz"
    simulate_dataset(C1(), trajectories=1, duration=0.05, rate=200.0).save(data)
    evaluate = ["evaluate", "--model", str(run), "--data", str(data)]
    control = ["control", "--model", str(run), "--system", "c1"]
    collect = ["collect", *control[1:], "--out", str(tmp_path / "c.npz")]
    simulate = ["simulate", "--system", "c1", "--out", str(tmp_path / "s.npz")]
    cases = [
        ([*evaluate, "--horizons", "inf"], "--horizons: must be a finite"),
        ([*evaluate, "--horizons", "1e308"], "beyond the data"),
        ([*control, "--u-limit", "inf"], "--u-limit: must be a finite"),
        ([*control, "--u-limit", "1e308"], "--u-limit: must be at most 3.4"),
        ([*control, "--u-limit", "2", "1"], "--u-limit: give L (|u| <= L) or LO HI with LO < HI"),
        ([*control, "--u-limit", "-1"], "--u-limit: must be a finite positive"),
        ([*control, "--u-limit", "0", "1e39"], "--u-limit: must be at most 3.4"),
        (
            [*simulate, "--trajectories", "1", "--duration", "0.05", "--process-noise", "1e300"],
            "non-finite",
        ),
        ([*collect, "--targets", "1e200", "--runs", "1", "--duration", "0.05"], "no equilibrium"),
        ([*evaluate, "--threads", "100000"], "threads must be at most"),
        ([*control, "--starts", "1000000000"], "machine's memory"),
        ([*control, "--starts", "1", "--duration", "1e9"], "machine's memory"),
        ([*collect, "--targets", "0", "--runs", "1000000000"], "machine's memory"),
        ([*collect, "--targets", "0", "--duration", "1e9"], "machine's memory"),
        ([*simulate, "--trajectories", "1000000000"], "machine's memory"),
    ]
    for argv, message in cases:
        assert _exit_code(argv) == 2, argv
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ": error:" in ln]
        assert len(lines) == 1 and message in lines[0], (argv, lines)
    assert not any(p.name in ("c.npz", "s.npz") for p in tmp_path.iterdir())


def test_negative_numbers_are_values_of_every_numeric_list_option() -> None:
    from flinn.cli import _build_parser

    parser = _build_parser()
    args = parser.parse_args(
        [
            "control",
            "--model",
            "R",
            "--system",
            "c1",
            "--poles",
            "-1e9",
            "-4.",
            "--x-eq",
            "-1E-3",
            "-2",
        ]
    )
    assert args.poles == [-1e9, -4.0] and args.x_eq == [-1e-3, -2.0]
    args = parser.parse_args(
        ["collect", "--model", "R", "--system", "c1", "--out", "o.npz", "--targets", "-1e3", "-.5"]
    )
    assert args.targets == [-1e3, -0.5]
    args = parser.parse_args(
        ["export", "--model", "R", "--format", "c", "--out", "c.c", "--lqr", "1e2", "-1e0"]
    )
    assert args.lqr == [100.0, -1.0]


def test_train_refuses_one_file_given_twice(
    logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "twice"
    other_spelling = f"{logs.parent}/./{logs.name}"
    assert main(["train", "--data", str(logs), "--data", other_spelling, "--out", str(out)]) == 2
    err = capsys.readouterr()
    assert "twice" in err.err and "run folder" not in err.out and not out.exists()


def test_init_refuses_a_run_whose_training_data_changed(
    run: Path, logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "run"
    copy.mkdir()
    for f in run.iterdir():
        if f.is_file():
            (copy / f.name).write_bytes(f.read_bytes())
    moved = tmp_path / "logs.csv"
    data = Dataset.load(logs)
    Dataset(data.x + 1e-3, data.u, data.dt, state_names=data.state_names).to_csv(moved)
    (copy / "source.json").write_text(json.dumps({"data": str(moved)}))
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    argv = ["train", "--init", str(copy), "--config", str(config), "--out", str(tmp_path / "fine")]
    assert main(argv) == 2
    assert "changed since" in capsys.readouterr().err and not (tmp_path / "fine").exists()


def test_train_reads_a_gzipped_csv_and_refuses_other_gz_first(
    logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    gz = tmp_path / "logs.csv.gz"
    Dataset.load(logs).save(gz)
    run = tmp_path / "gz-run"
    assert main(["train", "--data", str(gz), "--config", str(config), "--out", str(run)]) == 0
    assert (run / "best.safetensors").is_file()
    bad = tmp_path / "logs.npz.gz"
    bad.write_bytes(b"")
    out = tmp_path / "never"
    capsys.readouterr()
    assert main(["train", "--data", str(bad), "--config", str(config), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert ".csv.gz" in captured.err and "run folder" not in captured.out and not out.exists()


def test_u_limit_lo_hi_is_one_pair_for_every_input() -> None:
    from flinn.cli.options import u_limit_for

    assert u_limit_for((0.0, 2.0), 2).tolist() == [[0.0, 0.0], [2.0, 2.0]]
    assert u_limit_for((0.0, 2.0), 1) == (0.0, 2.0) and u_limit_for(3.0, 2) == 3.0
