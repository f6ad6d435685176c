"""The paper's noise study: learned vs analytic with measurement or process noise."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..analytic import AnalyticLinearization
from ..data import Dataset
from ..errors import ArgumentError
from ..generation import simulate_experiment
from ..models import FLNet
from ..signals import InputSignal, MultiSineConfig
from ..systems import ControlAffineSystem
from .analytic_prediction import baseline_predict
from .metrics import ErrorCurve, ErrorStats, error_at_horizons, error_curve
from .prediction import predict_dataset

__all__ = ["NOISE_KINDS", "NoiseComparison", "NoisySet", "compare_under_noise", "noisy_set"]

NOISE_KINDS = ("measurement", "process")


@dataclass(frozen=True)
class NoisySet:
    """Simulated data with noise, keeping what only a simulation knows.

    Attributes:
        dataset: what a user would log: measured states and inputs.
        x_true: (N, K+1, n) the true states.
        signal: the continuous-time input that drove the runs.
        kind, variance: the noise.
    """

    dataset: Dataset
    x_true: np.ndarray
    signal: InputSignal
    kind: str
    variance: float


def noisy_set(
    system: ControlAffineSystem,
    kind: str,
    variance: float,
    trajectories: int,
    duration: float,
    rate: float,
    seed: int,
    excitation: MultiSineConfig | None = None,
) -> NoisySet:
    """Simulate ``trajectories`` runs with Gaussian ``kind`` noise of the given variance."""
    if kind not in NOISE_KINDS:
        raise ArgumentError(f"noise kind must be one of {NOISE_KINDS}, got {kind!r}")
    exp = simulate_experiment(
        system,
        trajectories,
        duration,
        rate,
        seed=seed,
        excitation=excitation,
        measurement_noise_var=variance if kind == "measurement" else 0.0,
        process_noise_var=variance if kind == "process" else 0.0,
    )
    return NoisySet(
        dataset=exp.dataset,
        x_true=exp.simulation.x_true,
        signal=exp.signal,
        kind=kind,
        variance=variance,
    )


@dataclass(frozen=True)
class NoiseComparison:
    """Errors against the TRUE states on a noisy test set, learned and analytic (exact model)."""

    kind: str
    variance: float
    learned: ErrorStats
    learned_curve: ErrorCurve
    analytic: ErrorStats
    analytic_curve: ErrorCurve


def compare_under_noise(
    model: FLNet,
    system: ControlAffineSystem,
    test: NoisySet,
    horizons: Sequence[float],
    progress: Callable[[int], None] | None = None,
    batch_size: int = 50,
) -> NoiseComparison:
    """Both methods see only what a real controller sees: v from measured states.

    The analytic linearization uses the exact model; with measurement noise its v is
    computed from the measured state (noise held over each sampling period); with process
    noise the true state jumps at each sample, and the baseline follows the recorded states.
    """
    x_hat = np.stack(predict_dataset(model, test.dataset))
    lin = AnalyticLinearization(system)
    data = test.dataset
    x_an = np.empty_like(test.x_true)
    for start in range(0, data.num_trajectories, batch_size):
        rows = slice(start, min(start + batch_size, data.num_trajectories))
        x0 = torch.tensor(test.x_true[rows, 0])
        kwargs = {}
        if test.kind == "process":
            kwargs["restart"] = test.x_true[rows]
        else:
            kwargs["measurement_offsets"] = data.x[rows] - test.x_true[rows]
        pred = baseline_predict(
            system, lin, x0, lambda t, rows=rows: test.signal(t)[rows], data.times, **kwargs
        )
        x_an[rows] = pred.x_hat
        if progress is not None:
            progress(rows.stop)
    return NoiseComparison(
        kind=test.kind,
        variance=test.variance,
        learned=error_at_horizons(x_hat, test.x_true, data.dt, horizons),
        learned_curve=error_curve(x_hat, test.x_true, data.dt),
        analytic=error_at_horizons(x_an, test.x_true, data.dt, horizons),
        analytic_curve=error_curve(x_an, test.x_true, data.dt),
    )
