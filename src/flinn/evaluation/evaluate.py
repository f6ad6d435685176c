"""Judge a learned model on test trajectories, side by side with the analytic baseline."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..data import Dataset
from ..errors import ArgumentError
from ..models import FLNet
from ..systems import ControlAffineSystem
from .baseline import BaselineEvaluation, evaluate_analytic
from .metrics import (
    DEFAULT_HORIZONS,
    ErrorCurve,
    ErrorStats,
    error_at_horizons,
    error_curve,
    horizon_index,
)
from .peers import PeerEvaluation, evaluate_peers
from .prediction import predict_dataset
from .single_step import SingleStepError, single_step_on_dataset

__all__ = ["Evaluation", "evaluate_model", "horizons_within"]


@dataclass(frozen=True)
class Evaluation:
    """A learned model's errors on one dataset, with the analytic baseline's where known.

    ``peers`` holds the peer models' errors (DMDc, EDMDc, SINDYc...) by name, measured on the
    same trajectories and horizons; empty unless peers were asked for.
    """

    system: str | None
    state_names: tuple[str, ...]
    learned: ErrorStats
    learned_curve: ErrorCurve
    single_step: SingleStepError
    analytic: BaselineEvaluation | None
    peers: Mapping[str, PeerEvaluation] = field(default_factory=dict)
    #: The model's prior alone (its analytic prediction, run like the baseline), for a
    #: model with a prior and a known system; its ``model`` is the prior's recorded name.
    prior: BaselineEvaluation | None = None

    @property
    def horizons(self) -> tuple[float, ...]:
        return self.learned.horizons

    def to_json(self) -> dict[str, Any]:
        """flinn's machine-readable results (the same layout as ``flinn baseline``'s)."""
        out: dict[str, Any] = {
            "system": self.system,
            "state_names": list(self.state_names),
            "horizons": list(self.horizons),
            "learned": self.learned.to_json(),
            "single_step": {"learned": self.single_step.to_json()},
        }
        if self.analytic is not None:
            out["analytic"] = self.analytic.to_json()
        if self.prior is not None:
            out["prior"] = self.prior.to_json()
        if self.peers:
            # One block per peer, named like "learned" and "analytic", with the same keys.
            out["peers"] = list(self.peers)
            out.update({name: peer.to_json() for name, peer in self.peers.items()})
        return out


def horizons_within(dataset: Dataset, horizons: Sequence[float] | None = None) -> list[float]:
    """The requested horizons (default 0.1, 0.5, 1, 2 s) that fit in the shortest trajectory.

    Given ``horizons`` are checked here, before any work (DataError for one that is not a
    positive whole number of samples within the data), and a repeated one is kept once.
    """
    length = (int(dataset.lengths.min()) - 1) * dataset.dt
    if horizons is not None:
        chosen = list(dict.fromkeys(float(h) for h in horizons))
        for h in chosen:
            horizon_index(h, dataset.dt, int(dataset.lengths.min()))
        return chosen
    return [h for h in DEFAULT_HORIZONS if h <= length + 1e-9] or [length]


def evaluate_model(
    model: FLNet,
    dataset: Dataset,
    system: ControlAffineSystem | None = None,
    horizons: Sequence[float] | None = None,
    exact_baseline: bool = False,
    baseline_progress: Callable[[int], None] | None = None,
    peers: Sequence[str] = (),
    train: Dataset | None = None,
    on_missing_extra: Callable[[str, str], None] | None = None,
    peer_options: Mapping[str, Mapping[str, object]] | None = None,
    peer_system: ControlAffineSystem | None = None,
    peer_log: Callable[[str], None] | None = None,
) -> Evaluation:
    """Long-horizon and single-step errors of ``model`` on ``dataset``; with a known
    ``system``, the analytic baseline (paper's uncertain model unless ``exact_baseline``)
    measured on the same trajectories.

    ``peers`` names peer models (:func:`flinn.evaluation.peers.peer_names`) to fit on
    ``train`` (hyper-parameters chosen on its validation split) and measure on the same
    trajectories; see :func:`flinn.evaluation.peers.evaluate_peers` for ``on_missing_extra``
    and ``peer_options``. ``peer_system`` is the true system for the peers that use one
    (``sindyc-fl``, run like the analytic baseline); default ``system``. ``peer_log`` gets
    the peers' progress lines (their hyper-parameter searches can take minutes)."""
    horizons = horizons_within(dataset, horizons)
    ev = _learned_evaluation(model, dataset, system, horizons)
    if system is None and not peers:
        return ev
    dense = _dense(dataset)
    analytic = prior = None
    if system is not None:
        analytic = evaluate_analytic(
            dense,
            system,
            model_system=system if exact_baseline else None,
            horizons=horizons,
            progress=baseline_progress,
        )
    if system is not None and model.config.prior is not None:
        prior = _prior_alone(model, dense, system, analytic, exact_baseline, horizons)
    peer_results: dict[str, PeerEvaluation] = {}
    if peers:
        if train is None:
            raise ArgumentError("peers need training data: pass train")
        peer_results = evaluate_peers(
            list(peers),
            train,
            dense,
            horizons,
            peer_system if peer_system is not None else system,
            on_missing_extra=on_missing_extra,
            options=peer_options,
            log=peer_log,
        )
    return dataclasses.replace(ev, analytic=analytic, peers=peer_results, prior=prior)


def _learned_evaluation(
    model: FLNet, dataset: Dataset, system: ControlAffineSystem | None, horizons: list[float]
) -> Evaluation:
    """The learned model's errors alone: long-horizon statistics on the common length (the
    shortest trajectory) and the single-step errors; no baseline, no peers."""
    steps = int(dataset.lengths.min())
    preds = predict_dataset(model, dataset)
    x_hat = np.stack([p[:steps] for p in preds])
    x = np.stack([t.x[:steps] for t in dataset])
    return Evaluation(
        system=system.name if system is not None else dataset.system,
        state_names=dataset.state_names,
        learned=error_at_horizons(x_hat, x, dataset.dt, horizons),
        learned_curve=error_curve(x_hat, x, dataset.dt),
        single_step=single_step_on_dataset(model, dataset),
        analytic=None,
    )


def _dense(dataset: Dataset) -> Dataset:
    """``dataset`` as one dense block cut to its shortest trajectory (itself when it is
    dense already), for the baseline and the peers."""
    if dataset.is_dense:
        return dataset
    steps = int(dataset.lengths.min())
    return Dataset(
        np.stack([t.x[:steps] for t in dataset]),
        np.stack([t.u[:steps] for t in dataset]),
        dataset.dt,
        dataset.system,
        dataset.state_names,
        # The excitation in the metadata lets the baseline rebuild the exact input.
        metadata=dataset.metadata,
    )


def _prior_alone(
    model: FLNet,
    dataset: Dataset,
    system: ControlAffineSystem,
    analytic: BaselineEvaluation | None,
    exact_baseline: bool,
    horizons: Sequence[float],
) -> BaselineEvaluation:
    """The analytic prediction on ``dataset`` of ``model``'s prior (the system its checkpoint
    rebuilt): the uncertain-model baseline itself when the prior is ``nominal:<system>``
    (already computed), else run like it."""
    spec = str(model.config.prior)
    name = spec.split(":sha256:")[0]
    if analytic is not None and not exact_baseline and spec == f"nominal:{system.name}":
        return dataclasses.replace(analytic, model=name)
    prior = model.prior_maps.model
    found = evaluate_analytic(dataset, system, model_system=prior, horizons=horizons)
    return dataclasses.replace(found, model=name)
