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
from ..simulate import MultiInput
from ..systems import ControlAffineSystem
from .analytic_prediction import BaselinePrediction, baseline_predict
from .metrics import DEFAULT_HORIZONS, ErrorCurve, ErrorStats, error_at_horizons, error_curve

__all__ = ["BaselineEvaluation", "dataset_input", "dataset_inputs_multi", "evaluate_analytic"]

#: At most this many recorded states are checked for the decoupling matrix's invertibility.
_CHECKED_STATES = 8192


@dataclass(frozen=True)
class BaselineEvaluation:
    """Errors of the analytic feedback linearization on one dataset.

    Attributes:
        model: "uncertain" (the paper's slightly wrong model) or "exact".
        stats: |x_hat - x| at the horizons.
        curve: |x_hat - x| over the whole time axis.
        input_source: "excitation" (exact continuous input rebuilt from the dataset's
            metadata), "samples" (input linearly interpolated between logged samples) or,
            for a multi-input system, "held samples" (each logged sample held over its
            sampling period, as the multi-input simulator drives a system).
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


def dataset_inputs_multi(dataset: Dataset, m: int) -> tuple[np.ndarray | MultiInput, str]:
    """The input behind a dense dataset of a system with ``m`` inputs, and its source.

    The dataset's own excitation (a :class:`~flinn.simulate.MultiInput` in its
    metadata) where the data were simulated with ``hold = "signal"`` and it reproduces the
    recorded samples (to 1e-9): ``(signal, "excitation")``. Otherwise the logged samples,
    (N, K+1, m), held over each sampling period: ``(u, "held samples")``; exact for data
    from :func:`flinn.simulate.simulate` with its m-input default ``hold = "zoh"``.
    """
    u = np.array(dataset.u, dtype=np.float64).reshape(dataset.num_trajectories, -1, m)
    meta = dataset.metadata or {}
    generator = meta.get("generator")
    spec = meta.get("excitation")
    if spec and isinstance(generator, dict) and generator.get("hold") == "signal":
        try:
            signal = MultiInput.from_metadata(spec)
            if np.allclose(signal.sample_at(dataset.times).numpy(), u, atol=1e-9, rtol=0):
                return signal, "excitation"
        except (KeyError, TypeError, ValueError):  # ArgumentError is a ValueError
            pass
    return u, "held samples"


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

    A system with m >= 2 inputs runs through its declared outputs (the first state of each
    chain) with the input of :func:`dataset_inputs_multi`; a
    :class:`~flinn.analytic.SingularDecouplingError` is raised first where the model's
    decoupling matrix is singular at some recorded state.
    """
    if dataset.n != true_system.n:
        raise DataError(
            f"dataset has {dataset.n} states but system {true_system.name!r} has {true_system.n}"
        )
    if model_system is None:
        uncertain = getattr(true_system, "uncertain", None)
        if uncertain is None:
            raise ArgumentError("the system has no uncertain model: pass model_system")
        model_system = uncertain()
    predict, source = _predictor(dataset, true_system, model_system, method)
    x_data = dataset.x
    x_hat = np.empty_like(x_data)
    x_true = np.empty_like(x_data)
    unconverged = 0
    for start in range(0, dataset.num_trajectories, batch_size):
        stop = min(start + batch_size, dataset.num_trajectories)
        pred = predict(slice(start, stop))
        x_hat[start:stop], x_true[start:stop] = pred.x_hat, pred.x_true
        unconverged += pred.unconverged
        if progress is not None:
            progress(stop)
    return BaselineEvaluation(
        model="exact" if model_system == true_system else "uncertain",
        stats=error_at_horizons(x_hat, x_data, dataset.dt, horizons),
        curve=error_curve(x_hat, x_data, dataset.dt),
        input_source=source,
        resimulation_error=float(np.abs(x_true - x_data).max()),
        unconverged=unconverged,
    )


#: ``predict(rows) -> BaselinePrediction`` for a slice of a dataset's trajectories.
_Predictor = Callable[[slice], BaselinePrediction]


def _predictor(
    dataset: Dataset,
    true_system: ControlAffineSystem,
    model_system: ControlAffineSystem,
    method: str,
) -> tuple[_Predictor, str]:
    m = true_system.m
    if dataset.m != m:
        raise DataError(f"dataset has {dataset.m} inputs but system {true_system.name!r} has {m}")
    if model_system.m != m:
        raise ArgumentError(
            f"model_system must have {m} input(s) like {true_system.name!r}, "
            f"got {type(model_system).__name__} with {model_system.m}"
        )
    linearization = AnalyticLinearization(model_system)
    if m > 1:  # one output of relative degree n is the single-input model's premise
        states = dataset.x.reshape(-1, dataset.n)
        stride = max(1, states.shape[0] // _CHECKED_STATES)
        linearization.check(torch.from_numpy(np.array(states[::stride])))
    inputs, source = dataset_input(dataset) if m == 1 else dataset_inputs_multi(dataset, m)

    def predict(rows: slice) -> BaselinePrediction:
        batch: np.ndarray | Callable[[float], Tensor]
        if callable(inputs):

            def batch(t: float) -> Tensor:
                return inputs(t)[rows]

        else:
            batch = inputs[rows]
        x0 = torch.tensor(dataset.x[rows, 0], dtype=torch.float64)
        return baseline_predict(true_system, linearization, x0, batch, dataset.times, method=method)

    return predict, source
