"""``flinn train`` end to end: the run folder is locked, never clobbers, and every failure is
one line with exit 2 and a summary that says so."""

from __future__ import annotations

import errno
import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

import flinn.training.trainer as trainer_module
from flinn.cli import main
from flinn.data import Dataset
from flinn.generation import simulate_dataset
from flinn.systems import C1
from flinn.training import load_config, simulate_zero_input, start_run

_HOLDER = """
import sys
from flinn.training.lock import hold_run_lock

with hold_run_lock(sys.argv[1]):
    print("locked", flush=True)
    sys.stdin.read()
"""


@contextmanager
def lock_held_elsewhere(root: Path) -> Iterator[subprocess.Popen]:
    """Another process holding ``root``'s lock for the block (killed at its end)."""
    with subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(root)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    ) as child:
        try:
            assert child.stdout is not None and child.stdout.readline().strip() == "locked"
            yield child
        finally:
            child.kill()
            child.wait(timeout=60)


TINY = (
    "epochs = 2\nsteps_per_epoch = 2\nbatch_size = 8\nwindow = 5\ncurriculum = []\n"
    "validation_fraction = 0.34\n"
    "[model]\nalpha_hidden = [8]\nbeta_hidden = [8]\ncoupling_hidden = [8]\n"
)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("train")
    data = root / "c1.npz"
    simulate_dataset(C1(), trajectories=4, duration=0.2, rate=200.0, seed=0).save(data)
    config = root / "tiny.toml"
    config.write_text(TINY)
    run = root / "done"
    assert main(["train", "--data", str(data), "--config", str(config), "--out", str(run)]) == 0
    return {"data": data, "config": config, "run": run}


def _train(files: dict[str, Path], out: Path, *extra: str) -> int:
    return main(
        ["train", "--data", str(files["data"]), "--config", str(files["config"]), "--out", str(out)]
        + list(extra)
    )


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("flinn")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _copy_run(files: dict[str, Path], tmp_path: Path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(files["run"], run)
    return run


def test_a_run_in_use_by_another_process_is_refused(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy_run(files, tmp_path)
    before = (run / "metrics.jsonl").read_text()
    with lock_held_elsewhere(run) as other:
        assert main(["train", "--resume", str(run)]) == 2
        assert f"in use by another flinn process (pid {other.pid})" in _one_error_line(capsys)
        assert _train(files, run) == 2
        assert f"pid {other.pid}" in _one_error_line(capsys)
    assert (run / "metrics.jsonl").read_text() == before
    # The holder is gone (killed): its lock file is left behind and blocks nothing.
    assert (run / ".lock").exists()
    assert main(["train", "--resume", str(run)]) == 0


def test_out_never_overwrites_a_users_folder(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    for name in ("config.toml", "summary.json", "data.npz"):
        (mine / name).write_text(f"my {name}")
    assert main(["train", "--system", "c1", "--epochs", "1", "--out", str(mine)]) == 2
    assert "refusing to overwrite its files" in _one_error_line(capsys)
    for name in ("config.toml", "summary.json", "data.npz"):
        assert (mine / name).read_text() == f"my {name}"
    (tmp_path / "file").write_text("a file")
    assert _train(files, tmp_path / "file") == 2
    assert "is a file" in _one_error_line(capsys)
    assert _train(files, tmp_path / "file" / "run") == 2
    assert "is a file, not a folder" in _one_error_line(capsys)


def test_a_rejected_start_leaves_no_folder(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_text("not an npz")
    out = tmp_path / "run"
    assert (
        main(["train", "--data", str(bad), "--config", str(files["config"]), "--out", str(out)])
        == 2
    )
    _one_error_line(capsys)
    assert not out.exists()
    data = Dataset.load(files["data"])
    flat = tmp_path / "flat.npz"
    Dataset(data.x, np.zeros_like(data.u), dt=data.dt).save(flat)
    assert (
        main(["train", "--data", str(flat), "--config", str(files["config"]), "--out", str(out)])
        == 2
    )
    assert "does not excite the system" in _one_error_line(capsys)
    assert not out.exists()
    assert _train(files, out, "--device", "nonsense") == 2  # refused inside train
    _one_error_line(capsys)
    assert not out.exists()


def test_a_full_disk_is_one_line_and_the_summary_says_failed(
    files: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def full_disk(path, *args):  # noqa: ANN001, ANN002, ANN202
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(trainer_module, "save_checkpoint", full_disk)
    out = tmp_path / "run"
    assert _train(files, out) == 2
    line = _one_error_line(capsys)
    assert "No space left on device" in line and "last.safetensors" in line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped"] == "failed" and "No space left" in summary["error"]


_FILE_SIZE_LIMITED = """
import resource, signal, sys
from flinn.cli import main

signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (8000, 8000))  # the last checkpoint needs ~11 kB
sys.exit(main(sys.argv[1:]))
"""


def test_a_file_size_limit_is_one_line_and_the_summary_says_failed(
    files: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "run"
    argv = ["train", "--data", str(files["data"]), "--config", str(files["config"])]
    child = subprocess.run(
        [sys.executable, "-c", _FILE_SIZE_LIMITED, *argv, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = [line for line in child.stderr.splitlines() if line.startswith("flinn")]
    assert child.returncode == 2 and len(lines) == 1, child.stderr[-3000:]
    assert "File too large" in lines[0] and "Traceback" not in child.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped"] == "failed" and "File too large" in summary["error"]


def test_resume_refuses_an_edited_architecture(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy_run(files, tmp_path)
    config = run / "config.toml"
    config.write_text(config.read_text().replace("coupling_hidden = [8]", "coupling_hidden = [16]"))
    assert load_config(config).model.coupling_hidden == (16,)
    assert main(["train", "--resume", str(run)]) == 2
    line = _one_error_line(capsys)
    assert "no longer matches the checkpoint's architecture" in line
    assert "coupling_hidden = (16,) (checkpoint: (8,))" in line


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("source.json", "[]"),
        ("source.json", '{"data": 1}'),
        ("source.json", "{"),
        ("source.json", '{"data": "c1.npz", "system": "c99"}'),
        ("source.json", "{}"),
        ("summary.json", '{"initial_validation_error": "0.5"}'),
        ("summary.json", "null"),
        ("summary.json", " " * 2_000_000),
    ],
)
def test_resume_with_hostile_json_is_one_line(
    files: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    name: str,
    content: str,
) -> None:
    run = _copy_run(files, tmp_path)
    (run / name).write_text(content)
    assert main(["train", "--resume", str(run)]) == 2
    assert name in _one_error_line(capsys)


def test_a_huge_learning_rate_exits_2_and_the_summary_says_diverged(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "hot.toml"
    config.write_text("learning_rate = 1000.0\n" + TINY)
    out = tmp_path / "run"
    argv = ["train", "--data", str(files["data"]), "--config", str(config), "--out", str(out)]
    assert main(argv) == 2
    assert "diverged" in _one_error_line(capsys)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped"] == "diverged"


def test_two_stage_start_run_simulates_zero_input_like_the_data(
    files: dict[str, Path], tmp_path: Path
) -> None:
    data = Dataset.load(files["data"])
    zero = simulate_zero_input(C1(), like=data, seed=5)
    assert (zero.num_trajectories, zero.dt, zero.x.shape) == (4, data.dt, data.x.shape)
    assert np.all(zero.u == 0) and not np.allclose(zero.x[:, 0], data.x[:, 0])
    config = load_config(files["config"]).replace(strategy="two-stage")
    result = start_run(config, tmp_path / "run", data=files["data"], system="c1", progress=False)
    saved = Dataset.load(tmp_path / "run" / "zero_input.npz")
    assert saved.x.shape == data.x.shape and np.all(saved.u == 0)
    assert [r["stage"] for r in result.history] == ["stage1", "stage2"]
    source = json.loads((tmp_path / "run" / "source.json").read_text())
    assert source == {"data": str(files["data"].resolve()), "system": "c1"}


def test_init_fine_tunes_on_the_runs_own_data_plus_more(
    files: dict[str, Path], tmp_path: Path
) -> None:
    """``--init RUN --data more.npz``: RUN's data and the new data together, from RUN's
    weights and normalisers; the domain grows; the run folder alone is enough to resume."""
    from flinn.training import load_run

    start = _copy_run(files, tmp_path)
    more = tmp_path / "more.npz"
    wider = simulate_dataset(C1(), trajectories=3, duration=0.2, rate=200.0, seed=9)
    # Every added sample lies beyond the first run's box and input range.
    wider = Dataset(wider.x + 20.0, wider.u + 20.0, wider.dt, wider.system, wider.state_names)
    wider.save(more)
    out = tmp_path / "tuned"
    args = ["train", "--init", str(start), "--data", str(more), "--config", str(files["config"])]
    assert main([*args, "--out", str(out), "--learning-rate", "1e-12"]) == 0
    data = Dataset.load(out / "data.npz")
    assert data.num_trajectories == 4 + 3
    assert np.array_equal(data.x[4:], wider.x)
    assert (out / "init.safetensors").read_bytes() == (start / "best.safetensors").read_bytes()
    source = json.loads((out / "source.json").read_text())
    assert source["init"] == "init.safetensors" and len(source["sources"]) == 2
    before, after = load_run(start).model, load_run(out).model
    assert np.array_equal(before.x_norm.std.numpy(), after.x_norm.std.numpy())
    weights = {k: v for k, v in after.state_dict().items() if not k.endswith(("_min", "_max"))}
    for key, value in before.state_dict().items():
        if key in weights:
            assert np.allclose(weights[key].numpy(), value.numpy(), atol=1e-6), key
    # At least one added trajectory is in the training split (2 of 7 are held out).
    assert np.all(after.x_max.numpy() > before.x_max.numpy() + 10.0)
    assert np.array_equal(after.x_min.numpy(), before.x_min.numpy())
    assert float(after.u_max) > float(before.u_max) + 10.0
    shutil.rmtree(start)  # the fine-tuned run holds everything it needs
    assert main(["train", "--resume", str(out)]) == 0


def test_several_data_files_train_together(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "both"
    data = str(files["data"])
    second = tmp_path / "second.npz"  # another file (one file given twice is refused)
    d = Dataset.load(data)
    Dataset(d.x[:, ::-1].copy(), d.u[:, ::-1].copy(), d.dt, d.system).save(second)
    assert main(["train", "--data", data, "--data", str(second), "--config", str(files["config"]),
                 "--out", str(out)]) == 0  # fmt: skip
    assert Dataset.load(out / "data.npz").num_trajectories == 8
    assert json.loads((out / "source.json").read_text())["data"] == "data.npz"


def test_init_from_a_missing_run_is_one_line(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", "--init", str(tmp_path / "nope"), "--data", str(files["data"])]) == 2
    assert "nope" in _one_error_line(capsys)
    assert not any(tmp_path.iterdir())


class _Killed(BaseException):
    """A SIGKILL played in-process: nothing after it runs (no clean-up, no summary)."""


def _killed_before_first_epoch(
    files: dict[str, Path], out: Path, monkeypatch: pytest.MonkeyPatch, *, in_epoch_0: bool
) -> None:
    """Leave ``out`` as a train killed just after writing source.json (``in_epoch_0``: or
    during its first epoch, once the trainer wrote config, metrics and summary)."""
    import flinn.training.run as run_module
    from flinn.training.run_folder import RunFolder

    def killed(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise _Killed

    with monkeypatch.context() as patch:
        patch.setattr(run_module, "_discard", lambda folder: None)
        patch.setattr(RunFolder, "write_summary_best_effort", lambda self, summary: None)
        if in_epoch_0:
            patch.setattr(trainer_module, "_train", killed)
        else:
            patch.setattr(run_module, "train", killed)
        with pytest.raises(_Killed):
            _train(files, out)
    expected = {".lock", "config.toml", "source.json"}
    if in_epoch_0:
        expected |= {"metrics.jsonl", "summary.json"}
    assert {p.name for p in out.iterdir()} == expected


@pytest.mark.parametrize("in_epoch_0", [False, True])
def test_a_run_killed_before_its_first_epoch_starts_again(
    in_epoch_0: bool,
    files: dict[str, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    for how in ("the same command", "--resume"):
        out = tmp_path / how.replace(" ", "-")
        _killed_before_first_epoch(files, out, monkeypatch, in_epoch_0=in_epoch_0)
        config = load_config(out / "config.toml")  # what the killed run was to train with
        capsys.readouterr()
        code = (
            _train(files, out)
            if how == "the same command"
            else main(["train", "--resume", str(out)])
        )
        printed = capsys.readouterr().out
        assert code == 0, how
        assert "stopped before its first epoch: starting it again" in printed, how
        rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
        assert [r["epoch"] for r in rows] == list(range(config.epochs)), how
        assert load_config(out / "config.toml") == config
        assert json.loads((out / "summary.json").read_text())["stopped"] == "epochs"


def test_a_run_that_diverged_before_its_first_epoch_is_not_started_over(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Only a run stopped from outside starts again: a failure's summary says why, and stays."""
    out = tmp_path / "run"
    out.mkdir()
    (out / ".lock").write_text("")
    (out / "source.json").write_text(json.dumps({"data": str(files["data"])}))
    (out / "metrics.jsonl").write_text("")
    summary = json.dumps({"stopped": "diverged", "error": "the loss is NaN"})
    (out / "summary.json").write_text(summary)
    assert _train(files, out) == 2
    assert "saved no checkpoint" in _one_error_line(capsys)
    assert (out / "summary.json").read_text() == summary


def test_a_c1_default_run_trains_its_predictor_on_short_runs_and_keeps_the_papers_set(
    files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # flinn train --system c1: the predictor on 300 runs of 0.2 s, the control model on the
    # paper's 30 runs of 2 s of the same seed (docs/default_model.md, "C1's default data").
    import flinn.evaluation.control_model as control_module
    from flinn.training import RunFolder
    from flinn.training.problem import dataset_fingerprint

    given = []
    monkeypatch.setattr(
        control_module, "train_control_model", lambda run, model, data, *a, **k: given.append(data)
    )
    run = tmp_path / "c1"
    args = ["train", "--system", "c1", "--config", str(files["config"]), "--seed", "3"]
    assert main([*args, "--out", str(run)]) == 0
    folder = RunFolder(run)
    data, control = Dataset.load(folder.data), Dataset.load(folder.control_data)
    assert data.num_trajectories == 300 and data.x.shape[1] == 201
    paper = simulate_dataset(C1(), seed=3)
    assert dataset_fingerprint(control) == dataset_fingerprint(paper)
    assert folder.control_training_data() == folder.control_data
    assert folder.read_source()["control_data"] == "control-data.npz"
    assert len(given) == 1 and dataset_fingerprint(given[0]) == dataset_fingerprint(paper)
    # A run on the user's logs: one set for both models.
    mine = RunFolder(files["run"])
    assert mine.control_training_data() == mine.training_data() == files["data"].resolve()
    assert not mine.control_data.exists()
