"""``flinn baseline``, ``evaluate`` and ``predict`` on multi-input data (issue 10), called as a
user would: tiny arm and mixed-chains datasets simulated by ``flinn simulate``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from flinn.cli import main
from flinn.data import Dataset
from flinn.models import ModelConfig
from flinn.training import TrainConfig, train

TINY = TrainConfig(
    epochs=1,
    steps_per_epoch=2,
    batch_size=16,
    window=5,
    curriculum=(5,),
    curriculum_epochs=1,
    model=ModelConfig(alpha_hidden=(8,), beta_hidden=(8,), coupling_hidden=(8,)),
)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _simulate(system: str, path: Path, trajectories: int, duration: float, seed: int) -> Path:
    argv = ["simulate", "--system", system, "--trajectories", str(trajectories)]
    argv += ["--duration", str(duration), "--seed", str(seed), "--out", str(path)]
    assert main(argv) == 0
    return path


def test_baseline_on_the_arm(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _simulate("arm", tmp_path / "arm.npz", 2, 0.2, seed=1)
    wrong, exact = tmp_path / "b.json", tmp_path / "e.json"
    argv = ["baseline", "--data", str(data), "--horizons", "0.1", "0.2"]
    assert main([*argv, "--system", "arm", "--json", str(wrong)]) == 0
    out = capsys.readouterr().out
    assert "(two-link-arm, paper's uncertain model; input from held samples)" in out
    assert "warning" not in out  # the data re-integrate: the system is the right one
    assert main([*argv, "--exact", "--json", str(exact)]) == 0  # the system from the data
    assert "exact model" in capsys.readouterr().out
    payload = json.loads(wrong.read_text())
    # The single-input layout: system, state names, horizons and the "analytic" block.
    assert set(payload) == {"system", "state_names", "horizons", "analytic"}
    assert payload["system"] == "two-link-arm" and payload["horizons"] == [0.1, 0.2]
    assert payload["state_names"] == ["q1", "q2", "dq1", "dq2"]
    block = payload["analytic"]
    assert block["model"] == "uncertain" and block["unconverged_samples"] == 0
    mean = np.array(block["mean_abs_error"])
    assert mean.shape == (2, 4) and np.array(block["std_abs_error"]).shape == (2, 4)
    exact_mean = np.array(json.loads(exact.read_text())["analytic"]["mean_abs_error"])
    assert exact_mean.max() < 1e-8  # the exact model follows the data
    assert (mean > 1e-4).all()  # m2 10 % high and no friction: visibly off on every state


def test_baseline_on_mixed_data_and_logs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = _simulate("mixed", tmp_path / "mixed.npz", 2, 0.2, seed=2)
    assert main(["baseline", "--data", str(data), "--horizons", "0.2"]) == 0  # system from data
    out = capsys.readouterr().out
    assert "analytic baseline on 2 trajectories" in out and "(mixed-chains," in out
    assert all(name in out for name in ("x1", "x2", "x3"))
    # A CSV log has no metadata: the logged samples are held, which is how they were applied.
    logs = _simulate("mixed", tmp_path / "mixed.csv", 2, 0.2, seed=2)
    argv = ["baseline", "--data", str(logs), "--system", "mixed", "--horizons", "0.2", "--exact"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "input from held samples" in out and "warning" not in out


def test_evaluate_and_predict_on_mixed_data(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    train_data = _simulate("mixed", tmp_path / "train.npz", 6, 0.3, seed=3)
    test_data = _simulate("mixed", tmp_path / "test.npz", 2, 0.2, seed=4)
    run = tmp_path / "run"
    train(Dataset.load(train_data), TINY, run, device="cpu", progress=False, log=lambda _: None)
    capsys.readouterr()
    report = tmp_path / "ev.json"
    argv = ["evaluate", "--model", str(run), "--data", str(test_data), "--horizons", "0.2"]
    # By default the analytic baseline of the system the data name runs alongside.
    assert main([*argv, "--json", str(report)]) == 0
    out = capsys.readouterr()
    assert "(analytic: uncertain model of mixed-chains)" in out.out
    assert "skipping" not in out.err
    payload = json.loads(report.read_text())
    assert payload["analytic"]["model"] == "uncertain"
    assert np.array(payload["analytic"]["mean_abs_error"]).shape == (1, 3)
    assert np.array(payload["learned"]["mean_abs_error"]).shape == (1, 3)
    # Asked for by name, with the exact model: it follows the data.
    exact = ["--baselines", "analytic", "--exact-baseline", "--json", str(report), "--force"]
    assert main([*argv, *exact]) == 0  # --force: replaces the first report
    assert "(analytic: exact model of mixed-chains)" in capsys.readouterr().out
    assert np.array(json.loads(report.read_text())["analytic"]["mean_abs_error"]).max() < 1e-8
    # predict: open-loop predictions with the logged inputs, u1 and u2 kept.
    pred_file = tmp_path / "pred.npz"
    argv = ["predict", "--model", str(run), "--data", str(test_data), "--out", str(pred_file)]
    assert main(argv) == 0
    assert "open-loop predictions of 2 trajectories" in capsys.readouterr().out
    pred, logged = Dataset.load(pred_file), Dataset.load(test_data)
    assert pred.m == 2 and pred.x.shape == logged.x.shape
    assert np.array_equal(pred.u, logged.u)
    assert np.array_equal(pred.x[:, 0], logged.x[:, 0]) and np.all(np.isfinite(pred.x))
