"""Run folders: what a new run may use, valid JSON out, checked JSON in, a repairable log."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flinn.errors import RunFolderError
from flinn.training import RunFolder
from flinn.training.run_folder import MAX_JSON_BYTES, finite_json


def test_a_new_run_needs_a_new_or_empty_folder(tmp_path: Path) -> None:
    RunFolder(tmp_path / "new" / "run").check_new()
    RunFolder(tmp_path).check_new()  # empty
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunFolderError, match="is a file, not a run folder"):
        RunFolder(tmp_path / "file").check_new()
    with pytest.raises(RunFolderError, match="file is a file, not a folder"):
        RunFolder(tmp_path / "file" / "run").check_new()
    user = tmp_path / "mine"
    user.mkdir()
    (user / "data.npz").write_text("my data")
    with pytest.raises(RunFolderError, match="not empty and not a flinn run \\(data.npz\\)"):
        RunFolder(user).check_new(allow_inputs=False)
    RunFolder(user).check_new(allow_inputs=True)  # train does not write data.npz
    (user / "summary.json").write_text("{}")
    with pytest.raises(RunFolderError, match="not empty and not a flinn run"):
        RunFolder(user).check_new()
    (user / ".lock").write_text("")
    (user / "metrics.jsonl").write_text("")
    with pytest.raises(RunFolderError, match="saved no checkpoint"):
        RunFolder(user).check_new()
    (user / "last.safetensors").write_text("")
    with pytest.raises(RunFolderError, match="already holds a training run: use --resume"):
        RunFolder(user).check_new()


def test_json_out_is_always_valid() -> None:
    text = finite_json({"a": float("inf"), "b": [float("nan"), 1.5], "c": {"d": -float("inf")}})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": {"d": None}}


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("[1, 2]", "must hold a JSON object, not list"),
        ('{"data": 3}', "data must be a file name"),
        ('{"system": ["c1"]}', "system must be a file name or system name"),
        ('{"data": "d.npz"', "not readable JSON"),
        ("[" * 100_000 + "]" * 100_000, "larger than|not readable JSON"),
        (" " * (MAX_JSON_BYTES + 1) + "{}", "larger than"),
        (b"\xff\xfe{}", "not readable JSON"),
    ],
)
def test_hostile_source_json_is_one_clear_error(
    tmp_path: Path, content: str | bytes, message: str
) -> None:
    folder = RunFolder(tmp_path)
    if isinstance(content, bytes):
        folder.source.write_bytes(content)
    else:
        folder.source.write_text(content)
    with pytest.raises(RunFolderError, match=message) as info:
        folder.read_source()
    assert "\n" not in str(info.value)


def test_hostile_summary_json_is_one_clear_error(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path)
    folder.summary.write_text('{"initial_validation_error": "low"}')
    with pytest.raises(RunFolderError, match="initial_validation_error must be a number"):
        folder.read_summary()
    folder.summary.write_text('"running"')
    with pytest.raises(RunFolderError, match="JSON object"):
        folder.read_summary()
    folder.summary.write_text('{"initial_validation_error": null}')
    assert folder.read_summary() == {"initial_validation_error": None}


def test_repair_metrics_matches_the_log_to_the_checkpoint(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path)
    rows = [{"epoch": k, "val_error": 1.0 / (k + 1)} for k in range(4)]
    folder.start_metrics()
    for row in rows[:2]:
        folder.append_metrics(row)
    # The checkpoint saw epoch 2, whose row the log lost: it comes back.
    assert folder.repair_metrics(3, rows[2]) == []
    assert folder.read_metrics() == rows[:3]
    # Rows past the checkpoint go (those epochs run again).
    folder.append_metrics(rows[3])
    assert folder.repair_metrics(3, rows[2]) == [] and folder.read_metrics() == rows[:3]
    # A damaged tail is cut, and what cannot be recovered is said.
    with open(folder.metrics, "a") as fh:
        fh.write('{"epoch": 3, "val')
    with pytest.raises(RunFolderError, match="damaged at line 4"):
        folder.read_metrics()
    notes = folder.repair_metrics(5, None)
    assert folder.read_metrics() == rows[:3] and "lacks epochs 3..4" in notes[0]
