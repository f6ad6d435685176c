"""The paper's analytic baseline measured on a dataset, the way learned models are measured."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..analytic import AnalyticLinearization
from ..data import Dataset
from ..errors import ArgumentError, DataError
from ..signals import MultiSine, SampledInput
from ..systems import ControlAffineSystem, require_single_input
from .analytic_prediction import baseline_predict
from .metrics import DEFAULT_HORIZONS, ErrorCurve, ErrorStats, error_at_horizons, error_curve

__all__ = ["BaselineEvaluation", "dataset_input", "evaluate_analytic"]


@dataclass(frozen=True)
class BaselineEvaluation:
    """Errors of the analytic feedback linearization on one dataset.

    Attributes:
        model: "uncertain" (the paper's slightly wrong model) or "exact".
        stats: |x_hat - x| at the horizons.
        curve: |x_hat - x| over the whole time axis.
        input_source: "excitation" (exact continuous input rebuilt from the dataset's
            metadata) or "samples" (input linearly interpolated between logged samples).
        resimulation_error: max |x_true - x_data| between the re-integrated true system and
            the recorded states; large values mean the data did not come from that system.
        unconverged: samples where mapping z back to x (Newton) did not converge.
    """

    model: str
    stats: ErrorStats
    curve: ErrorCurve
    input_source: str
    resimulation_error: float
    unconverged: int = 0

    def to_json(self) -> dict[str, object]:
        """The ``"analytic"`` block of flinn's JSON results (``baseline`` and ``evaluate``)."""
        return {
            **self.stats.to_json(),
            "model": self.model,
            "input_source": self.input_source,
            "unconverged_samples": self.unconverged,
        }


def dataset_input(dataset: Dataset) -> tuple[Callable[[float], Tensor], str]:
    """The continuous-time input behind a dense dataset, as ``u_fn(t) -> (N,)``.

    Uses the exact excitation when the metadata describes one that reproduces the recorded
    samples (to 1e-9); otherwise interpolates the samples linearly.
    """
    spec = dataset.metadata.get("excitation") if dataset.metadata else None
    if spec:
        try:
            signal = MultiSine.from_metadata(spec)
            if np.allclose(signal.sample_at(dataset.times).numpy(), dataset.u, atol=1e-9, rtol=0):
                return signal, "excitation"
        except (KeyError, TypeError, ValueError):
            pass
    # A copy: the dataset's arrays are read-only, which torch warns about.
    return SampledInput(dataset.times, np.array(dataset.u)), "samples"


def evaluate_analytic(
    dataset: Dataset,
    true_system: ControlAffineSystem,
    model_system: ControlAffineSystem | None = None,
    horizons: Sequence[float] = DEFAULT_HORIZONS,
    method: str = "auto",
    batch_size: int = 50,
    progress: Callable[[int], None] | None = None,
) -> BaselineEvaluation:
    """Run the analytic baseline on every trajectory of a dense dataset.

    ``model_system`` is the model the linearization is derived from (default: the paper's
    uncertain model ``true_system.uncertain()``); the true system is integrated alongside
    (section IV.B of the paper), from each trajectory's recorded initial state and input.
    ``progress`` is called with the number of trajectories finished after each batch.
    Multi-input systems are refused (FlinnError): this baseline is single-input only yet.
    """
    require_single_input(true_system, "the analytic baseline")
    if dataset.n != true_system.n:
        raise DataError(
            f"dataset has {dataset.n} states but system {true_system.name!r} has {true_system.n}"
        )
    if model_system is None:
        uncertain = getattr(true_system, "uncertain", None)
        if uncertain is None:
            raise ArgumentError("the system has no uncertain model: pass model_system")
        model_system = uncertain()
    exact = model_system == true_system
    linearization = AnalyticLinearization(model_system)
    u_all, source = dataset_input(dataset)
    x_data = dataset.x
    x_hat = np.empty_like(x_data)
    x_true = np.empty_like(x_data)
    unconverged = 0
    for start in range(0, dataset.num_trajectories, batch_size):
        stop = min(start + batch_size, dataset.num_trajectories)
        rows = slice(start, stop)

        def u_fn(t: float, rows: slice = rows) -> Tensor:
            return u_all(t)[rows]

        x0 = torch.tensor(x_data[rows, 0], dtype=torch.float64)
        pred = baseline_predict(true_system, linearization, x0, u_fn, dataset.times, method=method)
        x_hat[rows], x_true[rows] = pred.x_hat, pred.x_true
        unconverged += pred.unconverged
        if progress is not None:
            progress(stop)
    return BaselineEvaluation(
        model="exact" if exact else "uncertain",
        stats=error_at_horizons(x_hat, x_data, dataset.dt, horizons),
        curve=error_curve(x_hat, x_data, dataset.dt),
        input_source=source,
        resimulation_error=float(np.abs(x_true - x_data).max()),
        unconverged=unconverged,
    )
