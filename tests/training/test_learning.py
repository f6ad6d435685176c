"""A short training run on the paper's C1 data really learns (about 40 s on 2 cores)."""

from __future__ import annotations

import torch

from flinn.generation import simulate_dataset
from flinn.systems import C1
from flinn.training import TrainConfig, train


def test_short_training_lowers_the_validation_error_tenfold() -> None:
    torch.set_num_threads(1)
    data = simulate_dataset(C1(), seed=0)  # the paper's 30 x 2 s at 1 kHz
    # The default recipe, cut to 14 epochs with a 3-epoch-per-stage window curriculum.
    result = train(data, TrainConfig(epochs=14, curriculum_epochs=3), progress=False)
    # Validation: open-loop 2 s predictions of 6 held-out trajectories, mean |x_hat - x|/std.
    assert result.initial_validation_error > 0.5
    assert result.best_validation_error < result.initial_validation_error / 10
    assert result.history[-1]["val_error"] < result.history[0]["val_error"]
