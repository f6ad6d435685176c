"""The CLI boundary: a user's mistake is one line on stderr and exit 2; bugs keep tracebacks."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from flinn import cli
from flinn.generation import simulate_dataset
from flinn.systems import C1


def test_os_errors_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def full_disk(*args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "out.npz"))

    monkeypatch.setattr("flinn.data.Dataset.save", full_disk)
    code = cli.main(
        [
            "simulate",
            "--system",
            "c1",
            "--trajectories",
            "1",
            "--duration",
            "0.01",
            "--out",
            str(tmp_path / "out.npz"),
        ]
    )
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("flinn")]
    assert code == 2
    assert len(lines) == 1 and "No space left on device" in lines[0] and "out.npz" in lines[0]


def test_a_bug_is_not_dressed_as_a_user_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Before, cli.main turned every ValueError and KeyError into "exit 2", hiding bugs.
    def broken(*args: object, **kwargs: object) -> None:
        raise KeyError("internal")

    monkeypatch.setattr("flinn.data.Dataset.save", broken)
    with pytest.raises(KeyError):
        cli.main(
            [
                "simulate",
                "--system",
                "c1",
                "--trajectories",
                "1",
                "--duration",
                "0.01",
                "--out",
                str(tmp_path / "out.npz"),
            ]
        )


def test_missing_data_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["baseline", "--data", str(tmp_path / "nope.npz")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "nope.npz" in err


def test_a_user_error_message_is_folded_to_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli._user_error("first\nsecond") == 2
    assert capsys.readouterr().err == "flinn: error: first second\n"


def test_unknown_device_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = simulate_dataset(C1(), trajectories=2, duration=0.02, rate=1000.0, seed=0)
    data.save(tmp_path / "d.npz")
    for device in ("foo", "meta"):
        code = cli.main(
            [
                "train",
                "--data",
                str(tmp_path / "d.npz"),
                "--epochs",
                "1",
                "--out",
                str(tmp_path / f"run-{device}"),
                "--device",
                device,
            ]
        )
        err = capsys.readouterr().err
        assert code == 2 and err.strip().count("\n") == 0 and "device" in err, err
