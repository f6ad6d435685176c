"""The training loop: it learns, it resumes exactly, it survives NaNs, it refuses bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import flinn.training.trainer as trainer_module
from flinn.data import Dataset
from flinn.errors import DataError, FlinnError, TrainingDiverged
from flinn.generation import simulate_dataset
from flinn.models import ModelConfig
from flinn.systems import C1
from flinn.training import TrainConfig, fit, load_checkpoint

SMALL = ModelConfig(alpha_hidden=(16, 16), beta_hidden=(16, 16), coupling_hidden=(16, 16))


@pytest.fixture(scope="module")
def c1_data() -> Dataset:
    return simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=0)


def _tiny(**changes) -> TrainConfig:  # noqa: ANN003
    base = dict(
        epochs=4,
        steps_per_epoch=3,
        batch_size=16,
        window=8,
        curriculum=(4,),
        curriculum_epochs=1,
        model=SMALL,
        validation_fraction=0.25,
    )
    base.update(changes)
    return TrainConfig(**base)


def test_run_folder_contents(c1_data: Dataset, tmp_path: Path) -> None:
    result = fit(c1_data, _tiny(), tmp_path / "run", progress=False)
    run = tmp_path / "run"
    for name in (
        "config.toml",
        "metrics.jsonl",
        "best.safetensors",
        "last.safetensors",
        "summary.json",
    ):
        assert (run / name).is_file(), name
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [0, 1, 2, 3]
    assert [r["window"] for r in rows] == [4, 8, 8, 8]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stopped"] == "epochs" and summary["epochs_run"] == 4
    assert summary["best_validation_error"] == pytest.approx(result.best_validation_error)
    best = load_checkpoint(run / "best.safetensors").model
    x, u = torch.randn(3, 6, 2), torch.randn(3, 6)
    assert torch.equal(best.predict(x, u), result.model.predict(x, u))


def test_interrupted_and_resumed_run_matches_the_uninterrupted_one(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = _tiny(epochs=5)
    full = fit(c1_data, config, tmp_path / "full", progress=False)

    original = trainer_module._train_epoch
    calls = {"n": 0}

    def interrupting(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(trainer_module, "_train_epoch", interrupting)
    part = fit(c1_data, config, tmp_path / "part", progress=False)
    assert part.stopped == "interrupted" and len(part.history) == 3
    monkeypatch.setattr(trainer_module, "_train_epoch", original)
    resumed = fit(c1_data, None, tmp_path / "part", resume=True, progress=False)
    keys = ("epoch", "window", "lr", "total", "l1", "val_error", "best_val_error")
    assert [{k: r[k] for k in keys} for r in resumed.history] == [
        {k: r[k] for k in keys} for r in full.history
    ]
    x, u = torch.randn(2, 9, 2), torch.randn(2, 9)
    assert torch.equal(resumed.model.predict(x, u), full.model.predict(x, u))


def test_a_non_finite_step_is_undone(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = trainer_module.flinn_loss
    calls = {"n": 0}

    def sometimes_nan(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        terms = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 2:
            return type(terms)(**{**terms.__dict__, "total": terms.total * math.nan})
        return terms

    monkeypatch.setattr(trainer_module, "flinn_loss", sometimes_nan)
    messages: list[str] = []
    result = fit(c1_data, _tiny(), tmp_path / "run", progress=False, log=messages.append)
    assert any("restored the last good state" in m for m in messages)
    assert result.history[0]["lr"] == pytest.approx(5e-4)
    for p in load_checkpoint(tmp_path / "run" / "last.safetensors").model.parameters():
        assert torch.isfinite(p).all()


def test_persistent_nan_stops_and_keeps_the_good_checkpoints(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = trainer_module.flinn_loss
    calls = {"n": 0}

    def nan_after_first_epoch(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        terms = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] > 3:  # epoch 0 has 3 good steps
            return type(terms)(**{**terms.__dict__, "total": terms.total * math.inf})
        return terms

    monkeypatch.setattr(trainer_module, "flinn_loss", nan_after_first_epoch)
    with pytest.raises(TrainingDiverged, match="last good checkpoints are kept"):
        fit(c1_data, _tiny(steps_per_epoch=3), tmp_path / "run", progress=False, log=lambda _: None)
    ckpt = load_checkpoint(tmp_path / "run" / "last.safetensors")
    assert ckpt.info["epoch"] == 0
    assert all(torch.isfinite(p).all() for p in ckpt.model.parameters())


def test_bad_inputs(c1_data: Dataset, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="at least 2 trajectories"):
        fit(c1_data.subset([0]), _tiny(), progress=False)
    with pytest.raises(FlinnError, match="needs zero-input trajectories"):
        fit(c1_data, _tiny(strategy="two-stage"), progress=False)
    with pytest.raises(FlinnError, match="cannot resume"):
        fit(c1_data, None, tmp_path / "empty", resume=True, progress=False)
    fit(c1_data, _tiny(epochs=1), tmp_path / "run", progress=False)
    with pytest.raises(FlinnError, match="already holds a training run"):
        fit(c1_data, _tiny(epochs=1), tmp_path / "run", progress=False)
    other = simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=1)
    with pytest.raises(DataError, match="differs from the data"):
        fit(other, None, tmp_path / "run", resume=True, progress=False)
    wrong_dt = Dataset(c1_data.x, c1_data.u, dt=0.001)
    zero = Dataset(np.zeros((2, 5, 2)), np.zeros((2, 5)), dt=0.001)
    with pytest.raises(DataError, match="sampling period"):
        fit(c1_data, _tiny(strategy="two-stage"), zero_input=zero, progress=False)
    with pytest.raises(DataError, match="sampling period"):
        from flinn.evaluation.prediction import predict_dataset

        predict_dataset(load_checkpoint(tmp_path / "run" / "best.safetensors").model, wrong_dt)


def test_two_stage_trains_gamma_first_then_beta(tmp_path: Path, c1_data: Dataset) -> None:
    zero = simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=3, zero_input=True)
    result = fit(
        c1_data,
        _tiny(strategy="two-stage", epochs=4, stage1_fraction=0.5),
        zero_input=zero,
        progress=False,
    )
    assert [r["stage"] for r in result.history] == ["stage1", "stage1", "stage2", "stage2"]
    assert result.model.config.input_form == "gamma-beta"
    # Under a time budget, stage 2 starts when stage 1 has spent its share of it.
    timed = fit(
        c1_data,
        _tiny(strategy="two-stage", epochs=1000, stage1_fraction=0.5, max_minutes=0.02),
        zero_input=zero,
        progress=False,
    )
    stages = [r["stage"] for r in timed.history]
    assert stages[0] == "stage1" and stages[-1] == "stage2" and len(stages) < 1000
