"""Prediction-error statistics: |x_hat - x| over time and at chosen horizons."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import DataError

__all__ = ["DEFAULT_HORIZONS", "ErrorCurve", "ErrorStats", "error_at_horizons", "error_curve"]

#: Horizons (seconds) at which flinn reports long-horizon error, as in the paper's figures.
DEFAULT_HORIZONS: tuple[float, ...] = (0.1, 0.5, 1.0, 2.0)


@dataclass(frozen=True)
class ErrorCurve:
    """Mean and standard deviation over trajectories of |x_hat_i(t) - x_i(t)|.

    Attributes:
        times: (K,) seconds since the start of each trajectory.
        mean: (K, n) mean absolute error per state.
        std: (K, n) standard deviation of the absolute error per state.
        count: number of trajectories averaged.
    """

    times: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    count: int


@dataclass(frozen=True)
class ErrorStats:
    """Absolute-error statistics at a few horizons.

    Attributes:
        horizons: horizons in seconds, length H.
        mean_abs_error: (H, n) mean over trajectories of |x_hat_i - x_i| at each horizon.
        std_abs_error: (H, n) its standard deviation over trajectories.
        count: number of trajectories.
    """

    horizons: tuple[float, ...]
    mean_abs_error: np.ndarray
    std_abs_error: np.ndarray
    count: int

    def to_json(self) -> dict[str, list[list[float]] | int]:
        """The ``{"mean_abs_error": [[...]], "std_abs_error": [[...]]}`` block of flinn's JSON."""
        return {
            "mean_abs_error": self.mean_abs_error.tolist(),
            "std_abs_error": self.std_abs_error.tolist(),
            "trajectories": self.count,
        }


def _check_pair(x_hat: np.ndarray, x: np.ndarray) -> None:
    if x_hat.shape != x.shape or x.ndim != 3:
        raise DataError(
            f"prediction shape {x_hat.shape} and data shape {x.shape} must match as (N, K+1, n)"
        )


def error_curve(x_hat: np.ndarray, x: np.ndarray, dt: float) -> ErrorCurve:
    """Error curve for predictions ``x_hat`` and data ``x``, both (N, K+1, n), period dt (s)."""
    x_hat, x = np.asarray(x_hat, dtype=np.float64), np.asarray(x, dtype=np.float64)
    _check_pair(x_hat, x)
    err = np.abs(x_hat - x)
    times = np.arange(x.shape[1]) * dt
    return ErrorCurve(times=times, mean=err.mean(axis=0), std=err.std(axis=0), count=x.shape[0])


def horizon_index(horizon: float, dt: float, samples: int) -> int:
    """Sample index of ``horizon`` seconds at period ``dt``; error if beyond ``samples``."""
    length = (samples - 1) * dt
    if not (math.isfinite(horizon) and horizon / dt < samples + 1):  # before int() overflows
        raise DataError(f"horizon {horizon} s is beyond the data, which is {length:g} s long")
    k = int(round(horizon / dt))
    if abs(k * dt - horizon) > 1e-6 * max(1.0, horizon):
        raise DataError(f"horizon {horizon} s is not a multiple of the sampling period {dt} s")
    if k < 0 or k >= samples:
        raise DataError(
            f"horizon {horizon} s is beyond the data, which is {(samples - 1) * dt:g} s long"
        )
    return k


def error_at_horizons(
    x_hat: np.ndarray, x: np.ndarray, dt: float, horizons: Sequence[float] = DEFAULT_HORIZONS
) -> ErrorStats:
    """|x_hat - x| statistics at ``horizons`` (s) for (N, K+1, n) arrays sampled every dt s.

    Sample 0 is the initial state (error zero by construction); horizon h is sample h/dt.

    Example:
        >>> x = np.zeros((2, 3, 1)); x_hat = x.copy(); x_hat[:, 2, 0] = [1.0, 3.0]
        >>> error_at_horizons(x_hat, x, dt=0.5, horizons=[1.0]).mean_abs_error.tolist()
        [[2.0]]
    """
    x_hat, x = np.asarray(x_hat, dtype=np.float64), np.asarray(x, dtype=np.float64)
    _check_pair(x_hat, x)
    idx = [horizon_index(h, dt, x.shape[1]) for h in horizons]
    err = np.abs(x_hat[:, idx, :] - x[:, idx, :])
    return ErrorStats(
        horizons=tuple(float(h) for h in horizons),
        mean_abs_error=err.mean(axis=0),
        std_abs_error=err.std(axis=0),
        count=x.shape[0],
    )
