"""Noise study pieces: noisy data keep the truth; the analytic baseline sees measured states."""

from __future__ import annotations

import numpy as np
import torch

from flinn.analytic import AnalyticLinearization
from flinn.evaluation.analytic_prediction import baseline_predict
from flinn.evaluation.noise import noisy_set
from flinn.systems import C1


def test_noisy_sets_keep_the_truth_apart() -> None:
    m = noisy_set(C1(), "measurement", 0.05, 4, 0.2, 200.0, seed=1)
    assert abs(np.var(m.dataset.x - m.x_true) - 0.05) < 0.01
    p = noisy_set(C1(), "process", 0.05, 4, 0.2, 200.0, seed=1)
    assert np.array_equal(p.dataset.x, p.x_true)  # process noise: measured = true


def test_baseline_with_measurement_offsets() -> None:
    system = C1()
    data = noisy_set(system, "measurement", 0.05, 3, 0.3, 200.0, seed=2)
    lin = AnalyticLinearization(system)
    x0 = torch.tensor(data.x_true[:, 0])
    times = data.dataset.times
    clean = baseline_predict(system, lin, x0, data.signal, times)
    zero = baseline_predict(
        system, lin, x0, data.signal, times, measurement_offsets=np.zeros_like(data.x_true)
    )
    noisy = baseline_predict(
        system, lin, x0, data.signal, times, measurement_offsets=data.dataset.x - data.x_true
    )
    # Zero offsets change nothing but the integration pieces (per sample interval).
    np.testing.assert_allclose(zero.x_hat, clean.x_hat, atol=1e-6)
    assert np.abs(clean.x_hat - clean.x_true).max() < 1e-5
    # Noise in the measured state makes the exact model's prediction drift.
    assert (
        np.abs(noisy.x_hat - noisy.x_true)[:, -1].mean()
        > 100 * np.abs(clean.x_hat - clean.x_true)[:, -1].mean()
    )
