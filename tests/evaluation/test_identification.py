"""Identification for control: closed-loop logs of the model's own controller with dither."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from flinn.cli import main
from flinn.data import Dataset
from flinn.errors import ControlError
from flinn.evaluation.identification import identification_data
from flinn.generation import simulate_dataset
from flinn.systems import C1
from flinn.training import TrainConfig, load_run, save_config

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ident")
    simulate_dataset(C1(), trajectories=12, duration=0.3, seed=0).save(root / "c1.npz")
    config = TrainConfig(epochs=2, steps_per_epoch=5, batch_size=16, window=20, curriculum=())
    save_config(config, root / "tiny.toml")
    args = ["train", "--data", str(root / "c1.npz"), "--config", str(root / "tiny.toml")]
    assert main([*args, "--out", str(root / "run")]) == 0
    return root / "run"


def test_logs_hold_each_target_within_the_input_range(tiny_run: Path) -> None:
    model = load_run(tiny_run).model
    data = identification_data(model, C1(), [0.0, 2.0], runs=5, duration=0.2, seed=3)
    assert data.num_trajectories == 5 and data.dt == model.dt and data.system == "c1"
    assert data.state_names == C1().state_names
    assert data.x.shape == (5, 201, 2)
    # Starts lie within a quarter box of their equilibrium (3 at x1 = 0, then 2 at x1 = 2).
    assert np.all(np.abs(data.x[:3, 0, 0]) <= 2.5 + 1e-9)
    assert np.all(np.abs(data.x[3:, 0, 0] - 2.0) <= 2.5 + 1e-9)
    low, high = float(model.u_min), float(model.u_max)
    assert data.u.min() >= low - 1e-9 and data.u.max() <= high + 1e-9
    assert data.u.std() > 0.1  # the dither excites the input
    assert data.metadata["generator"]["targets_x1"] == [0.0, 2.0]
    with pytest.raises(ControlError, match="at least the number of targets"):
        identification_data(model, C1(), [0.0, 1.0, 2.0], runs=2)


def test_start_fraction_sets_the_box_the_loops_start_in(tiny_run: Path) -> None:
    """Half the box (the benchmark's domain) reaches starts a quarter box cannot."""
    model = load_run(tiny_run).model
    wide = identification_data(model, C1(), [0.0], runs=12, duration=0.05, start_fraction=0.5)
    assert np.all(np.abs(wide.x[:, 0]) <= 5.0 + 1e-9)  # C1's box is +-10: half of it
    assert np.abs(wide.x[:, 0]).max() > 2.5  # beyond a quarter box
    assert wide.metadata["generator"]["start_fraction"] == 0.5
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ControlError, match="start_fraction must be in"):
            identification_data(model, C1(), [0.0], runs=1, start_fraction=bad)


def test_cli_collect_then_fine_tune(tiny_run: Path, tmp_path: Path) -> None:
    logs = tmp_path / "cl.npz"
    args = ["collect", "--model", str(tiny_run), "--system", "c1", "--out", str(logs)]
    assert main([*args, "--targets", "0", "1", "--runs", "2", "--duration", "0.1"]) == 0
    assert Dataset.load(logs).num_trajectories == 2
    out = tmp_path / "tuned"
    assert main(["train", "--init", str(tiny_run), "--data", str(logs), "--epochs", "1",
                 "--out", str(out)]) == 0  # fmt: skip
    assert Dataset.load(out / "data.npz").num_trajectories == 12 + 2
