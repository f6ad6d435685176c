"""The training loop: it learns, it resumes exactly, it survives NaNs, it refuses bad input."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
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
from flinn.training import TrainConfig, load_checkpoint, train
from flinn.training.trainer import start_note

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
    result = train(c1_data, _tiny(), tmp_path / "run", progress=False)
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


def _interrupt_epoch(monkeypatch: pytest.MonkeyPatch, call: int):  # noqa: ANN202
    """Make the ``call``-th epoch raise KeyboardInterrupt (Ctrl-C); returns the original."""
    original = trainer_module._train_epoch
    calls = {"n": 0}

    def interrupting(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls["n"] += 1
        if calls["n"] == call:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(trainer_module, "_train_epoch", interrupting)
    return original


def test_interrupted_and_resumed_run_matches_the_uninterrupted_one(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = _tiny(epochs=5)
    full = train(c1_data, config, tmp_path / "full", progress=False)

    original = _interrupt_epoch(monkeypatch, 4)
    part = train(c1_data, config, tmp_path / "part", progress=False)
    assert part.stopped == "interrupted" and len(part.history) == 3
    monkeypatch.setattr(trainer_module, "_train_epoch", original)
    resumed = train(c1_data, None, tmp_path / "part", resume=True, progress=False)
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
    result = train(c1_data, _tiny(), tmp_path / "run", progress=False, log=messages.append)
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
        train(
            c1_data, _tiny(steps_per_epoch=3), tmp_path / "run", progress=False, log=lambda _: None
        )
    ckpt = load_checkpoint(tmp_path / "run" / "last.safetensors")
    assert ckpt.info["epoch"] == 0
    assert all(torch.isfinite(p).all() for p in ckpt.model.parameters())


def test_bad_inputs(c1_data: Dataset, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="at least 2 trajectories"):
        train(c1_data.subset([0]), _tiny(), progress=False)
    with pytest.raises(FlinnError, match="needs zero-input trajectories"):
        train(c1_data, _tiny(strategy="two-stage"), progress=False)
    with pytest.raises(FlinnError, match="cannot resume"):
        train(c1_data, None, tmp_path / "empty", resume=True, progress=False)
    train(c1_data, _tiny(epochs=1), tmp_path / "run", progress=False)
    with pytest.raises(FlinnError, match="already holds a training run"):
        train(c1_data, _tiny(epochs=1), tmp_path / "run", progress=False)
    other = simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=1)
    with pytest.raises(DataError, match="differs from the data"):
        train(other, None, tmp_path / "run", resume=True, progress=False)
    wrong_dt = Dataset(c1_data.x, c1_data.u, dt=0.001)
    zero = Dataset(np.zeros((2, 5, 2)), np.zeros((2, 5)), dt=0.001)
    with pytest.raises(DataError, match="sampling period"):
        train(c1_data, _tiny(strategy="two-stage"), zero_input=zero, progress=False)
    with pytest.raises(DataError, match="sampling period"):
        from flinn.evaluation.prediction import predict_dataset

        predict_dataset(load_checkpoint(tmp_path / "run" / "best.safetensors").model, wrong_dt)


def test_two_stage_trains_gamma_first_then_beta(tmp_path: Path, c1_data: Dataset) -> None:
    zero = simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=3, zero_input=True)
    result = train(
        c1_data,
        _tiny(strategy="two-stage", epochs=4, stage1_fraction=0.5),
        zero_input=zero,
        progress=False,
    )
    assert [r["stage"] for r in result.history] == ["stage1", "stage1", "stage2", "stage2"]
    assert result.model.config.input_form == "gamma-beta"
    # Under a time budget, stage 2 starts when stage 1 has spent its share of it.
    timed = train(
        c1_data,
        _tiny(strategy="two-stage", epochs=1000, stage1_fraction=0.5, max_minutes=0.02),
        zero_input=zero,
        progress=False,
    )
    stages = [r["stage"] for r in timed.history]
    assert stages[0] == "stage1" and stages[-1] == "stage2" and len(stages) < 1000


# -- the NaN guard ---------------------------------------------------------------------------


def _nan_on_calls(monkeypatch: pytest.MonkeyPatch, bad: set[int]) -> None:
    """Make flinn_loss return NaN on the given (1-based) calls."""
    real = trainer_module.flinn_loss
    calls = {"n": 0}

    def patched(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        terms = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] in bad:
            return type(terms)(**{**terms.__dict__, "total": terms.total * math.nan})
        return terms

    monkeypatch.setattr(trainer_module, "flinn_loss", patched)


def _strict_json(path: Path) -> dict:
    def refuse(name: str) -> None:
        raise ValueError(f"{path} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_a_bad_step_rolls_back_to_the_last_good_step(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    two_steps = train(c1_data, _tiny(epochs=1, steps_per_epoch=2), progress=False)
    _nan_on_calls(monkeypatch, {3})  # the third step of the epoch fails and is undone
    undone = train(c1_data, _tiny(epochs=1, steps_per_epoch=3), progress=False, log=lambda _: None)
    # Back to the weights after step 2 (not to the start of the epoch), Adam's state too.
    for a, b in zip(two_steps.model.parameters(), undone.model.parameters(), strict=True):
        assert torch.equal(a, b)


def test_learning_rate_halvings_compound(c1_data: Dataset, monkeypatch: pytest.MonkeyPatch) -> None:
    _nan_on_calls(monkeypatch, {2, 3})
    result = train(c1_data, _tiny(epochs=1, steps_per_epoch=4), progress=False, log=lambda _: None)
    assert result.history[0]["lr"] == pytest.approx(1e-3 / 4, rel=1e-12)


def test_a_huge_learning_rate_fails_loudly(c1_data: Dataset, tmp_path: Path) -> None:
    run = tmp_path / "run"
    with pytest.raises(TrainingDiverged) as info:
        train(c1_data, _tiny(learning_rate=1000.0), run, progress=False, log=lambda _: None)
    message = str(info.value)
    assert "\n" not in message and "checkpoints are kept" not in message
    summary = _strict_json(run / "summary.json")
    assert summary["stopped"] == "diverged" and summary["error"] == message
    assert not (run / "best.safetensors").exists()


def test_nothing_learned_after_undone_steps_is_an_error(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A validation error that never improves on the untrained model's...
    monkeypatch.setattr(trainer_module, "validation_error", lambda *args: 1.0)
    messages: list[str] = []
    train(c1_data, _tiny(epochs=2), tmp_path / "plain", progress=False, log=messages.append)
    assert any("never fell below the initial model's" in m for m in messages)  # a warning
    # ... is an error when the NaN guard had to step in.
    _nan_on_calls(monkeypatch, {2})
    with pytest.raises(TrainingDiverged, match="nothing was learned"):
        train(c1_data, _tiny(epochs=2), tmp_path / "run", progress=False, log=lambda _: None)
    assert _strict_json(tmp_path / "run" / "summary.json")["stopped"] == "diverged"


def test_summary_is_valid_json_when_no_epoch_finished(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def interrupt(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer_module, "_train_epoch", interrupt)
    result = train(c1_data, _tiny(), tmp_path / "run", progress=False, log=lambda _: None)
    assert result.stopped == "interrupted" and result.best_validation_error == math.inf
    summary = _strict_json(tmp_path / "run" / "summary.json")
    assert summary["best_validation_error"] is None and summary["best_epoch"] == -1


# -- the run folder stays consistent -----------------------------------------------------------


def test_ctrl_c_while_saving_leaves_summary_and_best_checkpoint_agreeing(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    errors = iter([10.0, 5.0, 4.0, 3.0, 2.0, 1.0])  # every epoch improves
    monkeypatch.setattr(trainer_module, "validation_error", lambda *args: next(errors))
    real = trainer_module.save_checkpoint

    def ctrl_c_during_best_of_epoch_1(path, model, info, *rest):  # noqa: ANN001, ANN002, ANN202
        if info["kind"] == "best" and info["epoch"] == 1:
            signal.raise_signal(signal.SIGINT)  # a real Ctrl-C, in the middle of the saves
        return real(path, model, info, *rest)

    monkeypatch.setattr(trainer_module, "save_checkpoint", ctrl_c_during_best_of_epoch_1)
    run = tmp_path / "run"
    # Python's own Ctrl-C handler, whatever this process inherited (a job started in the
    # background of a non-interactive shell ignores SIGINT).
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        result = train(c1_data, _tiny(), run, progress=False, log=lambda _: None)
    finally:
        signal.signal(signal.SIGINT, inherited)
    assert result.stopped == "interrupted"
    summary = _strict_json(run / "summary.json")
    best = load_checkpoint(run / "best.safetensors")
    assert summary["best_epoch"] == best.info["epoch"] == result.best_epoch
    last = load_checkpoint(run / "last.safetensors")
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == list(range(last.info["epoch"] + 1))
    x, u = torch.randn(2, 5, 2), torch.randn(2, 5)
    assert torch.equal(best.model.predict(x, u), result.model.predict(x, u))


_KILLED_CHILD = """
import os, signal, sys
from flinn.atomic import atomic_write
from flinn.generation import simulate_dataset
from flinn.models import ModelConfig
from flinn.systems import C1
from flinn.training import RunFolder, TrainConfig, train

small = ModelConfig(alpha_hidden=(16, 16), beta_hidden=(16, 16), coupling_hidden=(16, 16))
config = TrainConfig(epochs=5, steps_per_epoch=3, batch_size=16, window=8, curriculum=(4,),
                     curriculum_epochs=1, model=small, validation_fraction=0.25)
data = simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=0)
real_append = RunFolder.append_metrics

def append_then_die(self, row):
    if row["epoch"] == 2:
        # SIGKILL halfway through writing epoch 2's files: a temporary file stays behind.
        def die(tmp):
            tmp.write_bytes(b"half a checkpoint")
            os.kill(os.getpid(), signal.SIGKILL)
        atomic_write(self.last, die)
    real_append(self, row)

RunFolder.append_metrics = append_then_die
train(data, config, sys.argv[1], progress=False)
"""


def test_a_run_killed_while_saving_resumes_with_every_metrics_row(
    c1_data: Dataset, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    child = subprocess.run(
        [sys.executable, "-c", _KILLED_CHILD, str(run)], capture_output=True, timeout=300
    )
    assert child.returncode == -signal.SIGKILL, child.stderr.decode()[-2000:]
    assert list(run.glob(".last.safetensors.*.tmp")), "the kill should leave a temporary file"
    resumed = train(c1_data, None, run, resume=True, progress=False, log=lambda _: None)
    assert not list(run.glob("*.tmp")), "resuming cleans up temporary files"
    full = train(c1_data, _tiny(epochs=5), tmp_path / "full", progress=False)
    keys = ("epoch", "window", "lr", "total", "val_error", "best_val_error")
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    expected = [{k: r[k] for k in keys} for r in full.history]
    assert [{k: r[k] for k in keys} for r in rows] == expected
    assert [{k: r[k] for k in keys} for r in resumed.history] == expected


def test_a_lost_metrics_row_comes_back_from_the_checkpoint(
    c1_data: Dataset, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    train(c1_data, _tiny(epochs=3), run, progress=False)
    lines = (run / "metrics.jsonl").read_text().splitlines()
    (run / "metrics.jsonl").write_text("\n".join(lines[:2]) + "\n")  # the log lost epoch 2
    config = _tiny(epochs=4)
    (run / "config.toml").write_text(
        (run / "config.toml").read_text().replace("epochs = 3", "epochs = 4")
    )
    resumed = train(c1_data, config, run, resume=True, progress=False, log=lambda _: None)
    assert [r["epoch"] for r in resumed.history] == [0, 1, 2, 3]
    assert json.loads(lines[2]) == resumed.history[2]


def test_constant_input_does_not_excite_the_system(c1_data: Dataset, tmp_path: Path) -> None:
    constant = Dataset(c1_data.x, np.full_like(c1_data.u, 0.5), dt=c1_data.dt)
    with pytest.raises(DataError, match="does not excite the system"):
        train(constant, _tiny(), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
    # Two-stage training's stage-1 data has u = 0 on purpose.
    zero = simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=3, zero_input=True)
    train(c1_data, _tiny(strategy="two-stage", epochs=2), zero_input=zero, progress=False)


def _rising_validation(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """Make every validation after the first worse than the one before: 1, 2, 3, ..."""
    seen: list[float] = []

    def rising(*args, **kwargs) -> float:  # noqa: ANN002, ANN003
        seen.append(float(len(seen) + 1))
        return seen[-1]

    monkeypatch.setattr(trainer_module, "_validate", rising)
    return seen


def _given_start(data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):  # noqa: ANN202
    """A trained model to start from and a copy of its weights; from then on every
    validation is worse than the last (:func:`_rising_validation`)."""
    start = train(data, _tiny(epochs=2), tmp_path / "start", progress=False).model
    weights = {k: v.clone() for k, v in start.state_dict().items()}
    _rising_validation(monkeypatch)
    return start, weights


def test_a_run_from_a_given_model_keeps_it_until_an_epoch_beats_it(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    start, weights = _given_start(c1_data, tmp_path, monkeypatch)
    notes: list[str] = []
    result = train(c1_data, _tiny(epochs=3), tmp_path / "tuned", init=start,
                   progress=False, log=notes.append)  # fmt: skip
    assert result.best_epoch == -1 and len(result.history) == 3
    assert result.best_validation_error == result.initial_validation_error == 1.0
    assert any("the best checkpoint is the start" in n for n in notes)
    assert "the given start validates at 1 before training" in notes  # no warning at 1
    summary = json.loads((tmp_path / "tuned" / "summary.json").read_text())
    assert summary["best_epoch"] == -1 and summary["best_validation_error"] == 1.0
    saved = load_checkpoint(tmp_path / "tuned" / "best.safetensors").model.state_dict()
    for key, value in weights.items():
        assert torch.equal(saved[key], value), key
        assert torch.equal(result.model.state_dict()[key], value), key
    last = load_checkpoint(tmp_path / "tuned" / "last.safetensors").model.state_dict()
    assert any(not torch.equal(last[k], v) for k, v in weights.items())


def test_a_run_from_new_weights_takes_its_first_epoch_as_best(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _rising_validation(monkeypatch)
    result = train(c1_data, _tiny(epochs=3), tmp_path / "run", progress=False)
    assert result.best_epoch == 0 and result.best_validation_error == 2.0


def test_a_kept_start_survives_a_first_epoch_that_diverges(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    start, weights = _given_start(c1_data, tmp_path, monkeypatch)
    scores = iter([1.0])
    monkeypatch.setattr(trainer_module, "_validate", lambda *a, **k: next(scores, math.nan))
    with pytest.raises(TrainingDiverged, match="best.safetensors still holds the given start"):
        train(c1_data, _tiny(epochs=2), tmp_path / "tuned", init=start, progress=False)
    saved = load_checkpoint(tmp_path / "tuned" / "best.safetensors").model.state_dict()
    for key, value in weights.items():
        assert torch.equal(saved[key], value), key


def test_a_start_worse_than_a_constant_prediction_is_called_so() -> None:
    assert start_note(0.07).endswith("validates at 0.07 before training")
    for bad in (44_246.2, math.inf, math.nan):
        assert "worse than predicting a constant" in start_note(bad)


def test_a_kept_start_survives_an_interruption(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    start, weights = _given_start(c1_data, tmp_path, monkeypatch)
    original = _interrupt_epoch(monkeypatch, 2)
    part = train(c1_data, _tiny(epochs=3), tmp_path / "tuned", init=start, progress=False)
    assert part.stopped == "interrupted" and len(part.history) == 1
    monkeypatch.setattr(trainer_module, "_train_epoch", original)
    resumed = train(c1_data, None, tmp_path / "tuned", resume=True, init=start, progress=False)
    assert resumed.best_epoch == -1 and len(resumed.history) == 3
    for key, value in weights.items():
        assert torch.equal(resumed.model.state_dict()[key], value), key


def test_a_run_from_a_given_model_stopped_before_its_first_epoch_starts_again(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    start = train(c1_data, _tiny(epochs=2), tmp_path / "start", progress=False).model
    original = _interrupt_epoch(monkeypatch, 1)
    part = train(c1_data, _tiny(epochs=2), tmp_path / "tuned", init=start, progress=False)
    assert part.stopped == "interrupted" and not part.history
    assert (tmp_path / "tuned" / "best.safetensors").is_file()  # the kept start
    monkeypatch.setattr(trainer_module, "_train_epoch", original)
    again = train(c1_data, _tiny(epochs=2), tmp_path / "tuned", init=start, progress=False)
    assert again.stopped == "epochs" and len(again.history) == 2
