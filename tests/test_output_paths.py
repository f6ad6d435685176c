"""The one rule for what a command writes: never onto its inputs, never onto a run's files,
never over an existing file without ``force`` (issue 25, defects 1 and 2)."""

from __future__ import annotations

from pathlib import Path

import pytest

from flinn.errors import OutputPathError
from flinn.output_paths import (
    RUN_FILE_NAMES,
    check_output_file,
    check_output_folder,
    is_run_folder,
)
from flinn.training import RunFolder
from flinn.training.lock import LOCK_NAME


def _run_folder(root: Path) -> Path:
    run = root / "R"
    run.mkdir()
    for name in ("config.toml", "metrics.jsonl", "best.safetensors", "summary.json"):
        (run / name).write_text(name)
    return run


def test_run_file_names_are_every_file_a_run_folder_names() -> None:
    folder = RunFolder(Path("R"))
    # Every path attribute a folder has (its files), whether a property or a file descriptor.
    paths = [getattr(folder, a) for a in dir(RunFolder) if not a.startswith("_") and a != "root"]
    names = {p.name for p in paths if isinstance(p, Path)} | {LOCK_NAME}
    assert names == set(RUN_FILE_NAMES)


def test_a_run_folder_is_recognised(tmp_path: Path) -> None:
    run = _run_folder(tmp_path)
    assert is_run_folder(run)
    starting = tmp_path / "S"
    starting.mkdir()
    (starting / LOCK_NAME).touch()
    (starting / "source.json").write_text("{}")
    assert is_run_folder(starting)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "config.toml").write_text("my settings")
    assert not is_run_folder(mine) and not is_run_folder(tmp_path / "absent")


@pytest.mark.parametrize("name", ["best.safetensors", "config.toml", "data.npz", "notes.txt"])
def test_a_runs_files_are_refused_even_with_force(tmp_path: Path, name: str) -> None:
    run = _run_folder(tmp_path)
    (run / "notes.txt").write_text("a file already there")
    for force in (False, True):
        with pytest.raises(OutputPathError, match="training run"):
            check_output_file(run / name, "--json", force=force)
    assert check_output_file(run / "predictions.npz") == run / "predictions.npz"  # a new name


def test_inputs_are_refused_by_any_spelling_even_with_force(tmp_path: Path) -> None:
    data = tmp_path / "data.npz"
    data.write_bytes(b"x")
    (tmp_path / "link.npz").symlink_to(data)
    spellings = [data, tmp_path / "." / "data.npz", str(tmp_path) + "/./data.npz", "link.npz"]
    for out in spellings:
        out = tmp_path / out if isinstance(out, str) and not out.startswith("/") else out
        with pytest.raises(OutputPathError, match=r"would overwrite --data"):
            check_output_file(out, inputs={"--data": data}, force=True)


def test_an_existing_file_needs_force_and_a_folder_is_refused(tmp_path: Path) -> None:
    mine = tmp_path / "results.json"
    mine.write_text("{}")
    with pytest.raises(OutputPathError, match="already exists: .* --force"):
        check_output_file(mine, "--json")
    assert check_output_file(mine, "--json", force=True) == mine
    assert check_output_file(tmp_path / "new.json", "--json") == tmp_path / "new.json"
    with pytest.raises(OutputPathError, match="is a folder"):
        check_output_file(tmp_path, force=True)


def test_an_output_folder_keeps_a_users_files(tmp_path: Path) -> None:
    figs = tmp_path / "figs"
    figs.mkdir()
    (figs / "origin.png").write_bytes(b"mine")
    with pytest.raises(OutputPathError, match="already holds origin.png"):
        check_output_folder(figs, "--plots", ["origin.png", "origin.pdf"])
    assert check_output_folder(figs, "--plots", ["origin.png"], force=True) == figs
    assert check_output_folder(figs, "--plots", ["tracking.png"]) == figs
    with pytest.raises(OutputPathError, match="training run"):
        check_output_folder(_run_folder(tmp_path), "--plots", ["origin.png"], force=True)
    with pytest.raises(OutputPathError, match="is a file"):
        check_output_folder(figs / "origin.png", "--plots")
