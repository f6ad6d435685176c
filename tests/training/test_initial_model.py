"""``--init``: which model a fine-tune starts from, on which data, with which config."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import flinn
from flinn.cli import main
from flinn.evaluation.control_model import ControlStage, train_control_model
from flinn.generation import simulate_dataset
from flinn.systems import C1
from flinn.training import TrainConfig, load_run, save_config
from flinn.training.config import load_config
from flinn.training.initial_model import initial_model

torch.set_num_threads(1)

#: 1-epoch trainings, two rounds of 5 loops of 0.1 s.
TINY = ControlStage(a5=1.0, first_epochs=1, round_epochs=1, runs=5, duration=0.1)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny run on C1 logs, with a tiny control model."""
    root = tmp_path_factory.mktemp("initial-model")
    simulate_dataset(C1(), trajectories=12, duration=0.3, seed=0).save(root / "c1.npz")
    simulate_dataset(C1(), trajectories=4, duration=0.3, seed=5).save(root / "more.npz")
    config = TrainConfig(epochs=2, steps_per_epoch=5, batch_size=16, window=20, curriculum=())
    save_config(config, root / "tiny.toml")
    out = root / "run"
    argv = ["train", "--data", str(root / "c1.npz"), "--config", str(root / "tiny.toml")]
    assert main([*argv, "--out", str(out)]) == 0
    data = flinn.Dataset.load(root / "c1.npz")
    config = load_config(out / "config.toml")
    predictor = load_run(out).model
    train_control_model(out, predictor, data, C1(), config, TINY, system="c1", log=lambda s: None)
    return out


def test_a_run_with_a_control_model_gives_it_with_its_last_rounds_data(run: Path) -> None:
    start = initial_model(run)
    assert start.role == "control"
    assert start.checkpoint == (run / "control" / "round2" / "last.safetensors").resolve()
    assert [p.name for p in start.data] == ["c1.npz", "round2-logs.npz"]
    assert start.config == start.checkpoint.parent / "config.toml"
    assert "best.safetensors fine-tunes the predictor" in start.describe(run)
    file = initial_model(run / "best.safetensors")
    assert (file.role, file.data, file.config) == ("file", (), None)


def test_a_control_model_with_its_own_data_gives_those(run: Path, tmp_path: Path) -> None:
    # C1's default run: the control model trained on control-data.npz (the paper's set), the
    # predictor on data.npz; --init on the run goes on from the control model's data.
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    shutil.copyfile(run.parent / "more.npz", copy / "control-data.npz")
    source = json.loads((copy / "source.json").read_text())
    (copy / "source.json").write_text(json.dumps({**source, "control_data": "control-data.npz"}))
    start = initial_model(copy)
    assert [p.name for p in start.data] == ["control-data.npz", "round2-logs.npz"]
    (copy / "control-data.npz").unlink()  # moved: no data known, as for a moved data file
    assert initial_model(copy).data == ()


def test_init_fine_tunes_the_control_model_as_one_more_round(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fine = tmp_path / "fine"
    more = run.parent / "more.npz"
    assert main(["train", "--init", str(run), "--data", str(more), "--out", str(fine)]) == 0
    out = capsys.readouterr().out
    assert "fine-tuning the control model of" in out and "initial model's own" in out
    source = json.loads((fine / "source.json").read_text())
    assert source["init_model"] == "control"
    assert source["init_from"].endswith("control/round2/last.safetensors")
    assert [Path(s).name for s in source["sources"]] == ["c1.npz", "round2-logs.npz", "more.npz"]
    config = load_config(fine / "config.toml")
    assert (config.loss.a5, config.learning_rate, config.epochs) == (1.0, 5e-4, 1)
    trained = flinn.Dataset.load(fine / "data.npz").num_trajectories
    logs = flinn.Dataset.load(run / "control" / "round2-logs.npz").num_trajectories
    assert trained == 12 + logs + 4
    again = initial_model(fine)  # a fine-tune of a control model is one too: its last
    assert (again.role, again.config) == ("control", fine / "config.toml")
    assert again.checkpoint == (fine / "last.safetensors").resolve()
    assert [p.name for p in again.data] == ["data.npz"]
    model = flinn.load(fine)  # the predictor slot is its best, the controllers its last
    last = load_run(fine, which="last").model
    assert model.control_model is not model
    assert torch.equal(model.control_model.A, last.A)
    assert main(["control", "--model", str(fine), "--system", "c1", "--starts", "2"]) == 0
    assert "runs on the control model of" in capsys.readouterr().out


def test_init_on_a_plain_run_fine_tunes_its_best_with_its_own_config(
    run: Path, tmp_path: Path
) -> None:
    plain = tmp_path / "plain"
    plain.mkdir()
    for name in ("best.safetensors", "last.safetensors", "config.toml"):
        (plain / name).write_bytes((run / name).read_bytes())
    start = initial_model(plain)
    assert (start.role, start.config, start.data) == ("predictor", plain / "config.toml", ())
    fine = tmp_path / "fine"
    more = run.parent / "more.npz"
    argv = ["train", "--init", str(plain), "--data", str(more), "--epochs", "1"]
    assert main([*argv, "--out", str(fine)]) == 0
    assert load_config(fine / "config.toml").loss.a5 == load_config(run / "config.toml").loss.a5


def test_changed_round_logs_are_refused(run: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    copy.mkdir()
    for path in run.rglob("*"):
        if path.is_file() and path.name != ".lock":
            target = copy / path.relative_to(run)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(path.read_bytes())
    logs = flinn.Dataset.load(run / "control" / "round2-logs.npz")
    logs.subset(range(logs.num_trajectories - 1)).save(copy / "control" / "round2-logs.npz")
    source = json.loads((copy / "source.json").read_text())
    (copy / "source.json").write_text(json.dumps({**source, "data": str(run.parent / "c1.npz")}))
    more = run.parent / "more.npz"
    assert (
        main(["train", "--init", str(copy), "--data", str(more), "--out", str(tmp_path / "x")]) == 2
    )
    assert not (tmp_path / "x").exists()


def test_the_python_api_says_when_it_fine_tunes_with_another_a5(run: Path, tmp_path: Path) -> None:
    from flinn.training.run import start_run

    said: list[str] = []
    config = TrainConfig(epochs=1, steps_per_epoch=2, batch_size=16, window=20, curriculum=())
    more = run.parent / "more.npz"
    start_run(config, tmp_path / "api", data=more, init=run, progress=False, log=said.append)
    assert any("was trained with a5 = 1; this run uses a5 = 0" in line for line in said), said
