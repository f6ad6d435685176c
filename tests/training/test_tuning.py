"""flinn tune: the search writes a loadable best config and honest provenance, shares a study
through its storage, records pruned trials, and fails in one line without Optuna."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from flinn.cli import main
from flinn.data import Dataset
from flinn.generation import simulate_dataset
from flinn.models import ModelConfig
from flinn.systems import C1
from flinn.training import TrainConfig, load_config, train
from flinn.training.lock import worker_slot
from flinn.training.problem import dataset_fingerprint
from flinn.training.tuning import (
    SEARCH_SPACE,
    Categorical,
    Float,
    Int,
    Widths,
    space_to_dict,
    suggest_config,
    tune,
)
from flinn.training.tuning.search import _sampler_seed

optuna = pytest.importorskip("optuna")

SMALL = ModelConfig(alpha_hidden=(16, 16), beta_hidden=(16, 16), coupling_hidden=(16, 16))
# Epoch 0 trains on windows of 4 steps, the later ones on 8 (the curriculum).
TINY = TrainConfig(
    epochs=4,
    steps_per_epoch=3,
    batch_size=16,
    window=8,
    curriculum=(4,),
    curriculum_epochs=1,
    validation_fraction=0.25,
    model=SMALL,
)
# Learning rates high enough that the validation error jumps about: the best epoch is not
# always the last, so a score taken from the wrong epoch shows.
TINY_SPACE = {
    "learning_rate": Float(2e-2, 1e-1, log=True),
    "batch_size": Categorical((8, 16)),
    "loss.a5": Categorical((0.0, 0.1)),
}
TINY_TOML = """epochs = 2
steps_per_epoch = 2
batch_size = 16
window = 8
curriculum = [4]
curriculum_epochs = 1
validation_fraction = 0.25
[model]
alpha_hidden = [16, 16]
beta_hidden = [16, 16]
coupling_hidden = [16, 16]
"""


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def c1_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "c1.npz"
    simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=0).save(path)
    return path


@pytest.fixture(scope="module")
def base_toml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("config") / "base.toml"
    path.write_text(TINY_TOML)
    return path


def _read(path: Path) -> dict:
    return json.loads(path.read_text())


def _metrics(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_the_search_space_builds_valid_configs_at_its_ends() -> None:
    assert SEARCH_SPACE["learning_rate"] == Float(1e-4, 1e-2, log=True)
    assert set(SEARCH_SPACE["loss.a5"].choices) == {0.0, 0.01, 0.1, 1.0}
    for end in (0, -1):
        params, expected = {}, {}
        for name, spec in SEARCH_SPACE.items():
            if isinstance(spec, (Float, Int)):
                params[name] = expected[name] = spec.low if end == 0 else spec.high
            elif isinstance(spec, Widths):
                expected[name] = spec.choices[end]
                params[name] = "x".join(map(str, spec.choices[end]))
            else:
                params[name] = expected[name] = spec.choices[end]
        config = suggest_config(optuna.trial.FixedTrial(params), TINY)
        for name, value in expected.items():
            head, _, field = name.rpartition(".")
            assert getattr(getattr(config, head) if head else config, field) == value, name
        assert config.epochs == TINY.epochs  # what the space leaves alone is the base's


def test_a_tiny_search_writes_best_config_and_provenance(c1_file: Path, tmp_path: Path) -> None:
    out, lines, config = tmp_path / "search", [], TINY
    result = tune(
        3, out, data=c1_file, config=config, space=TINY_SPACE, device="cpu", log=lines.append
    )
    assert len([line for line in lines if "validation error" in line and "; best " in line]) == 3
    provenance = _read(out / "provenance.json")
    assert provenance["trials"] == {
        "total": 3,
        "complete": 3,
        "pruned": 0,
        "failed": 0,
        "running": 0,
    }
    assert provenance["search_space"] == space_to_dict(TINY_SPACE)
    assert provenance["data"]["fingerprint"] == dataset_fingerprint(Dataset.load(c1_file))
    # The score is each run's own best validation error, read back from its run folder.
    runs = [out / "trials" / str(k) for k in range(3)]
    best_of_run = [_read(run / "summary.json")["best_validation_error"] for run in runs]
    for run, best in zip(runs, best_of_run, strict=True):
        assert min(r["val_error"] for r in _metrics(run)) == pytest.approx(best, rel=1e-12)
    assert provenance["best"]["validation_error"] == pytest.approx(min(best_of_run), rel=1e-12)
    winner = best_of_run.index(min(best_of_run))
    scores = [entry["validation_error"] for entry in provenance["every_trial"]]
    assert scores == pytest.approx(best_of_run, rel=1e-12)
    # So that a score taken from the wrong epoch shows: some run's best epoch is not its last.
    assert any(_read(run / "summary.json")["best_epoch"] < config.epochs - 1 for run in runs)
    assert provenance["best"]["trial"] == winner == result.best_trial
    assert load_config(out / "best_config.toml") == load_config(runs[winner] / "config.toml")
    assert _read(runs[0] / "source.json")["tune"] == {"study": "flinn", "trial": 0}
    # A second call on the same folder continues the study in its default journal file.
    again = tune(
        1, out, data=c1_file, config=config, space=TINY_SPACE, device="cpu", log=lines.append
    )
    assert (again.ran, again.complete) == (1, 4)
    assert _read(out / "provenance.json")["trials"]["total"] == 4
    assert (out / "trials" / "3" / "best.safetensors").is_file()


def test_two_processes_share_one_study_through_storage(
    c1_file: Path, base_toml: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["tune", "--data", str(c1_file), "--config", str(base_toml), "--device", "cpu"]
    common += ["--storage", storage, "--study", "shared", "--trials", "1"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--out", str(tmp_path / "b")]) == 0
    printed = capsys.readouterr().out
    assert "trial 0: validation error" in printed and "trial 1: validation error" in printed
    second = _read(tmp_path / "b" / "provenance.json")
    assert second["trials"]["total"] == second["trials"]["complete"] == 2
    assert second["search_space"] == space_to_dict(SEARCH_SPACE)
    assert (tmp_path / "a" / "trials" / "0").is_dir() and (tmp_path / "b" / "trials" / "1").is_dir()
    assert not (tmp_path / "b" / "trials" / "0").exists()
    best = second["best"]["trial"]
    assert load_config(tmp_path / "b" / "best_config.toml") == load_config(
        tmp_path / ("a" if best == 0 else "b") / "trials" / str(best) / "config.toml"
    )
    # The same study on other data would compare scores that mean different things.
    other = tmp_path / "other.npz"
    simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=5).save(other)
    again = ["tune", "--data", str(other), *common[3:], "--out", str(tmp_path / "c")]
    assert main(again) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "other data" in err
    assert not (tmp_path / "c").exists()


def test_a_system_search_simulates_its_data_once(
    c1_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import flinn.generation

    seeds: list[int] = []

    def paper_set(system, seed=0, **options):  # noqa: ANN001, ANN003, ANN202
        seeds.append(seed)  # the paper's set would take seconds: the tiny one stands in
        return Dataset.load(c1_file)

    monkeypatch.setattr(flinn.generation, "simulate_dataset", paper_set)
    out, space = tmp_path / "search", {"learning_rate": Float(1e-3, 1e-2, log=True)}
    for _ in range(2):
        tune(1, out, system="c1", config=TINY.replace(seed=3), space=space, log=lambda m: None)
    assert seeds == [3, 3]
    provenance = _read(out / "provenance.json")
    assert provenance["data"]["simulated"] == "c1 paper training set, seed 3"
    assert dataset_fingerprint(Dataset.load(out / "data.npz")) == provenance["data"]["fingerprint"]
    source = _read(out / "trials" / "1" / "source.json")
    assert (source["data"], source["system"]) == (str(Path("..", "..", "data.npz")), "c1")


class _AlwaysPrune(optuna.pruners.BasePruner):
    def prune(self, study, trial) -> bool:  # noqa: ANN001
        return True


def test_a_pruned_trial_is_recorded_as_pruned(c1_file: Path, tmp_path: Path) -> None:
    out, lines = tmp_path / "search", []
    space = {"learning_rate": Float(1e-3, 1e-2, log=True)}
    result = tune(
        1,
        out,
        data=c1_file,
        config=TINY,
        space=space,
        pruner=_AlwaysPrune(),
        device="cpu",
        log=lines.append,
    )
    assert (result.complete, result.pruned, result.best_config) == (0, 1, None)
    provenance = _read(out / "provenance.json")
    assert provenance["trials"]["pruned"] == 1 and provenance["best"] is None
    assert not (out / "best_config.toml").exists()
    run = out / "trials" / "0"
    assert _read(run / "summary.json")["stopped"] == "pruned"
    # Not during the curriculum (epoch 0, windows of 4): at the first full-window epoch.
    assert [r["window"] for r in _metrics(run)] == [4, 8]
    assert any("pruned at epoch 1" in line for line in lines)


def test_the_epoch_hook_sees_every_epoch_and_can_stop_training(
    c1_file: Path, tmp_path: Path
) -> None:
    data = Dataset.load(c1_file)
    seen: list[tuple[int, float]] = []
    result = train(data, TINY, progress=False, on_epoch=lambda e, v: seen.append((e, v)))
    assert seen == [(r["epoch"], r["val_error"]) for r in result.history]
    assert len(seen) == TINY.epochs

    class Stop(Exception):
        pass

    def stop_at_1(epoch: int, val: float) -> None:
        if epoch == 1:
            raise Stop

    with pytest.raises(Stop):
        train(data, TINY, tmp_path / "run", progress=False, on_epoch=stop_at_1)
    assert [r["epoch"] for r in _metrics(tmp_path / "run")] == [0, 1]


def test_without_optuna_the_error_is_one_line(
    c1_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna now raises ImportError
    out = tmp_path / "search"
    assert main(["tune", "--data", str(c1_file), "--trials", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install 'flinn[tune]'" in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--system", "nope"], "unknown system"),
        (["--system", "c1", "--data", "DATA"], "exactly one"),
        ([], "exactly one"),
        (["--data", "DATA", "--study", "a b"], "--study"),
        (["--data", "DATA", "--out", "FOREIGN"], "not a flinn tune folder"),
    ],
)
def test_bad_arguments_are_one_line(
    args: list[str], message: str, c1_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("a user's file")
    args = [str(c1_file) if a == "DATA" else str(foreign) if a == "FOREIGN" else a for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "search")]
    assert main(["tune", "--trials", "1", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "search").exists()
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]


def test_a_second_worker_in_the_same_folder_draws_other_trials(
    c1_file: Path, tmp_path: Path
) -> None:
    """Two processes started together on one study must not repeat each other's trials; a
    lone process keeps the seed that repeats on any machine."""
    assert _sampler_seed(0, 0) == int(np.random.SeedSequence([0, 0]).generate_state(1)[0])
    assert _sampler_seed(0, 0, worker=1) != _sampler_seed(0, 0)
    assert _sampler_seed(0, 0, shared=True) != _sampler_seed(0, 0)

    def first_trial(out: Path) -> str:  # its config, with the drawn learning rate
        tune(1, out, data=c1_file, config=TINY, space=TINY_SPACE, device="cpu", log=lambda m: 0)
        return (out / "trials" / "0" / "config.toml").read_text()

    alone = first_trial(tmp_path / "alone")
    assert first_trial(tmp_path / "again") == alone  # reproducible
    busy = tmp_path / "busy"
    busy.mkdir()
    with worker_slot(busy) as held:  # another live worker of this folder
        assert held == 0
        assert first_trial(busy) != alone
