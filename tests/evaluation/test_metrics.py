"""Error metrics agree with a hand computation on a synthetic case with known error."""

from __future__ import annotations

import numpy as np
import pytest

from flinn.errors import DataError
from flinn.evaluation import error_at_horizons, error_curve, format_error_table


def _synthetic() -> tuple[np.ndarray, np.ndarray]:
    # Three trajectories, 2 states, dt = 0.1 s, 21 samples; the error of trajectory i on
    # state j at time t is exactly (i + 1) * (j + 1) * t, so every statistic is known.
    t = np.arange(21) * 0.1
    x = np.random.default_rng(0).normal(size=(3, 21, 2))
    err = np.array([(i + 1) * np.outer(t, [1.0, 2.0]) for i in range(3)])
    signs = np.where(np.arange(21) % 2 == 0, 1.0, -1.0)[None, :, None]
    return x + signs * err, x


def test_error_at_horizons_matches_hand_computation() -> None:
    x_hat, x = _synthetic()
    stats = error_at_horizons(x_hat, x, dt=0.1, horizons=[0.5, 2.0])
    # mean over i of (i+1) = 2, population std of (1, 2, 3) = sqrt(2/3)
    expected_mean = np.array([[2 * 0.5, 4 * 0.5], [2 * 2.0, 4 * 2.0]])
    expected_std = np.sqrt(2 / 3) * np.array([[0.5, 1.0], [2.0, 4.0]])
    np.testing.assert_allclose(stats.mean_abs_error, expected_mean, rtol=1e-12)
    np.testing.assert_allclose(stats.std_abs_error, expected_std, rtol=1e-12)
    assert stats.count == 3
    np.testing.assert_allclose(stats.to_json()["mean_abs_error"], expected_mean, rtol=1e-12)


def test_error_curve_matches_hand_computation() -> None:
    x_hat, x = _synthetic()
    curve = error_curve(x_hat, x, dt=0.1)
    np.testing.assert_allclose(curve.times, np.arange(21) * 0.1, atol=1e-15)
    np.testing.assert_allclose(curve.mean[:, 1], 4 * curve.times, rtol=1e-12, atol=1e-14)


def test_bad_horizons_and_shapes() -> None:
    x_hat, x = _synthetic()
    with pytest.raises(DataError, match="beyond the data"):
        error_at_horizons(x_hat, x, dt=0.1, horizons=[5.0])
    with pytest.raises(DataError, match="not a multiple"):
        error_at_horizons(x_hat, x, dt=0.1, horizons=[0.125])
    with pytest.raises(DataError, match="must match"):
        error_at_horizons(x_hat[:2], x, dt=0.1)


def test_table_lists_every_value_and_ratio() -> None:
    x_hat, x = _synthetic()
    a = error_at_horizons(x_hat, x, dt=0.1, horizons=[1.0])
    b = error_at_horizons(x + 2 * (x_hat - x), x, dt=0.1, horizons=[1.0])
    text = format_error_table({"learned": a, "analytic": b}, ["x1", "x2"])
    assert "2 ± 0.816" in text and "4 ± 1.63" in text
    assert text.count("0.5") >= 2  # learned / analytic = 0.5 on both states
    md = format_error_table({"learned": a}, ["x1", "x2"], markdown=True)
    assert md.splitlines()[1].startswith("|---")
