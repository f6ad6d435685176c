"""The run's control model: trained after the predictor, used by its controllers."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

import flinn
from flinn.cli import main
from flinn.errors import CheckpointError
from flinn.evaluation import control_model as control_module
from flinn.evaluation.control_model import ControlStage, round_targets, train_control_model
from flinn.generation import simulate_dataset
from flinn.systems import C1
from flinn.training import TrainConfig, load_run, save_config
from flinn.training.config import load_config

torch.set_num_threads(1)

#: A stage small enough for the suite: 1-epoch trainings, two rounds of 5 loops of 0.1 s.
TINY = ControlStage(a5=1.0, first_epochs=1, round_epochs=1, runs=5, duration=0.1)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("control-model")
    simulate_dataset(C1(), trajectories=12, duration=0.3, seed=0).save(root / "c1.npz")
    config = TrainConfig(epochs=2, steps_per_epoch=5, batch_size=16, window=20, curriculum=())
    save_config(config, root / "tiny.toml")
    return {"data": root / "c1.npz", "config": root / "tiny.toml", "root": root}


def _train(files: dict[str, Path], out: Path, *extra: str) -> int:
    argv = ["train", "--data", str(files["data"]), "--config", str(files["config"])]
    return main([*argv, "--out", str(out), *extra])


@pytest.fixture()
def tiny_stage(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ControlStage, "for_config", classmethod(lambda cls, c, s: TINY))


def test_round_targets_are_the_benchmark_equilibrium_and_halves() -> None:
    assert round_targets("c1", 20.0) == [0.0, 1.0, -1.0, 2.0, -2.0]  # C1's x1 = 2
    assert round_targets(None, 4.0) == pytest.approx([0.0, 0.2, -0.2, 0.4, -0.4])


def test_default_stage_halves_the_predictors_epochs() -> None:
    stage = ControlStage.for_config(TrainConfig(epochs=52), "c1")
    assert (stage.a5, stage.first_epochs, stage.round_epochs) == (1.0, 52, 26)
    assert ControlStage.for_config(TrainConfig(epochs=1), None).round_epochs == 1
    assert ControlStage.for_config(TrainConfig(epochs=107), "c3").round_epochs == 26
    assert ControlStage.for_config(TrainConfig(epochs=5), None).a5 == 0.01


def test_control_model_is_recorded_and_drives_the_controllers(
    files: dict[str, Path], tmp_path: Path
) -> None:
    run = tmp_path / "run"
    assert _train(files, run) == 0  # logs alone: no plant, no control model
    predictor = load_run(run).model
    assert predictor.control_model is predictor
    before = {k: v.clone() for k, v in predictor.state_dict().items()}
    config = load_config(run / "config.toml")
    data = flinn.Dataset.load(files["data"])
    train_control_model(run, predictor, data, C1(), config, TINY, system="c1", log=lambda s: None)
    record = json.loads((run / "control" / "control.json").read_text())
    assert record["checkpoint"] == "round2/last.safetensors" and record["round_runs"] == [5, 5]
    assert record["round_seeds"] == [1, 2] and TINY.rounds == 2
    assert record["first_epochs"] == 1 and record["a5"] == 1.0
    model = flinn.load(run)
    control = model.control_model
    assert control is not model and control.config.outputs == model.config.outputs
    assert set(model.state_dict()) == set(before)  # not a submodule
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())  # predictor kept
    ctrl = model.controller(poles_per_second=[-3.0, -4.0])
    assert ctrl.model is control
    assert not torch.equal(control.A, model.A)  # it was trained on


def test_a_hostile_control_record_is_refused(files: dict[str, Path], tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert _train(files, run) == 0
    (run / "control").mkdir()
    record = run / "control" / "control.json"
    for payload in ('{"checkpoint": "../best.safetensors"}', "[1, 2]", '{"checkpoint": "x.pt"}'):
        record.write_text(payload)
        with pytest.raises(CheckpointError):
            load_run(run)
    assert main(["control", "--model", str(run), "--system", "c1"]) == 2


def test_an_interrupted_stage_leaves_the_predictor_in_charge(
    files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = control_module.train

    def interrupted(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        return dataclasses.replace(real(*args, **kwargs), stopped="interrupted")

    monkeypatch.setattr(control_module, "train", interrupted)
    run = tmp_path / "run"
    assert _train(files, run) == 0
    predictor, data = load_run(run).model, flinn.Dataset.load(files["data"])
    config = load_config(run / "config.toml")
    with pytest.raises(KeyboardInterrupt):
        train_control_model(run, predictor, data, C1(), config, TINY, log=lambda s: None)
    assert not (run / "control" / "control.json").exists()
    model = load_run(run).model
    assert model.control_model is model


def test_cli_trains_the_control_model_on_the_plant_and_resumes_it(
    files: dict[str, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    tiny_stage: None,
    capsys: pytest.CaptureFixture[str],
) -> None:
    run = tmp_path / "run"
    import flinn.evaluation.control_model as module

    real = module.train_control_model

    def stop(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise KeyboardInterrupt

    monkeypatch.setattr(module, "train_control_model", stop)
    assert _train(files, run, "--plant", "system:c1") == 130
    assert json.loads((run / "source.json").read_text())["control_plant"] == "system:c1"
    assert "interrupted" in capsys.readouterr().out
    monkeypatch.setattr(module, "train_control_model", real)
    assert main(["train", "--resume", str(run)]) == 0
    assert (run / "control" / "control.json").is_file()
    assert "control model in" in capsys.readouterr().out
    assert flinn.load(run).control_model is not flinn.load(run)


def test_cli_without_a_plant_or_with_no_control_model_trains_one_model(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _train(files, tmp_path / "logs") == 0
    assert "no plant to run an identification round on" in capsys.readouterr().out
    skipped = tmp_path / "skipped"
    assert _train(files, skipped, "--plant", "system:c1", "--no-control-model") == 0
    assert not (skipped / "control").exists()
    assert "control_plant" not in json.loads((skipped / "source.json").read_text())
    assert _train(files, tmp_path / "bad", "--plant", "nowhere.py:X") == 2
    assert not (tmp_path / "bad").exists()  # refused before training


def test_resume_with_a_plant_adds_a_control_model_to_a_finished_run(
    files: dict[str, Path], tmp_path: Path, tiny_stage: None, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    assert _train(files, run) == 0  # logs alone: the predictor only
    assert main(["train", "--resume", str(run), "--plant", "system:c1"]) == 0
    assert json.loads((run / "source.json").read_text())["control_plant"] == "system:c1"
    assert flinn.load(run).control_model is not flinn.load(run)
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--plant", "system:c1"]) == 0  # kept, said so
    assert "has a control model already" in capsys.readouterr().out
