"""Peers judged on test trajectories: the same horizons and statistics as flinn's model."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...data import Dataset
from ...errors import ArgumentError, DataError
from ...systems import ControlAffineSystem
from ..metrics import ErrorCurve, ErrorStats, error_at_horizons, error_curve
from .base import MissingExtra, Peer, UnsupportedData
from .linearization import SINDYcLinearization
from .registry import make_peer
from .sindyc import SINDYc

__all__ = ["PeerEvaluation", "evaluate_peer", "evaluate_peers"]


@dataclass(frozen=True)
class PeerEvaluation:
    """A fitted peer's open-loop errors on a dense test set.

    Attributes:
        name: the peer's registry name.
        stats: |x_hat - x| at the horizons over the trajectories that did not blow up (None
            when every one did).
        curve: the same over the whole time axis (None when every trajectory blew up).
        blown_up_fraction: share of test trajectories whose rollout blew up.
        fit_seconds: the final fit on the whole training data, seconds.
        selection_seconds: the hyper-parameter search on the validation split, seconds.
        predict_seconds: the rollouts of every test trajectory, seconds.
        hyperparameters: the setting chosen on the validation split.
    """

    name: str
    stats: ErrorStats | None
    curve: ErrorCurve | None
    blown_up_fraction: float
    fit_seconds: float
    selection_seconds: float
    predict_seconds: float
    hyperparameters: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The peer's block of flinn's JSON: ``learned``'s keys plus the peer's own."""
        block: dict[str, Any] = (
            self.stats.to_json()
            if self.stats is not None
            else {"mean_abs_error": None, "std_abs_error": None, "trajectories": 0}
        )
        return {
            **block,
            "blown_up_fraction": self.blown_up_fraction,
            "fit_seconds": self.fit_seconds,
            "selection_seconds": self.selection_seconds,
            "predict_seconds": self.predict_seconds,
            "hyperparameters": self.hyperparameters,
        }


def evaluate_peer(
    peer: Peer,
    test: Dataset,
    horizons: Sequence[float],
    system: ControlAffineSystem | None = None,
) -> PeerEvaluation:
    """Roll a fitted ``peer`` out on a dense ``test`` set and measure it at ``horizons`` (s)."""
    if not test.is_dense:
        raise DataError("peers are judged on trajectories of one length (a dense dataset)")
    start = time.perf_counter()
    prediction = peer.predict(test, system)
    seconds = time.perf_counter() - start
    keep = ~prediction.blown_up
    stats = curve = None
    if keep.any():
        x_hat = np.stack([p for p, k in zip(prediction.x_hat, keep, strict=True) if k])
        x = test.x[keep]
        stats = error_at_horizons(x_hat, x, test.dt, horizons)
        curve = error_curve(x_hat, x, test.dt)
    selection = peer.selection
    return PeerEvaluation(
        name=peer.name,
        stats=stats,
        curve=curve,
        blown_up_fraction=float(prediction.blown_up.mean()),
        fit_seconds=float(peer.fit_seconds or 0.0),
        selection_seconds=float(selection.seconds if selection is not None else 0.0),
        predict_seconds=seconds,
        hyperparameters=dict(peer.hyperparameters or {}),
    )


def evaluate_peers(
    names: Sequence[str],
    train: Dataset,
    test: Dataset,
    horizons: Sequence[float],
    system: ControlAffineSystem | None = None,
    validation_fraction: float = 0.2,
    seed: int = 0,
    on_missing_extra: Callable[[str, str], None] | None = None,
    options: Mapping[str, Mapping[str, Any]] | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, PeerEvaluation]:
    """Fit each named peer on ``train`` and judge it on ``test``.

    ``train`` is split by trajectory into fit and validation parts (``validation_fraction``,
    ``seed``: the split flinn's trainer makes with its defaults); each peer chooses its
    hyper-parameters on the validation part and is refit on the whole of ``train``. The test
    set is never seen before the final predictions. A peer whose optional extra is missing, or
    that cannot model the data (:class:`UnsupportedData`: ``sindyc-fl`` on several inputs), is
    reported to ``on_missing_extra(name, message)`` and skipped (raised when that is None).
    ``options`` maps a name to constructor options (e.g. a smaller ``grid``). ``log`` gets
    each peer's progress lines (:meth:`Peer.fit`'s, then one before its test predictions).
    """
    if train.n != test.n or not abs(train.dt - test.dt) <= 1e-9 * test.dt:
        raise DataError(
            f"training data ({train.n} states, dt {train.dt:g} s) and test data ({test.n} "
            f"states, dt {test.dt:g} s) must have the same states and sampling period"
        )
    if train.m != test.m:
        raise DataError(f"training data have {train.m} inputs but the test data have {test.m}")
    if len(set(names)) != len(names):
        raise ArgumentError(f"peers named twice: {', '.join(names)}")
    fit_part, validation = (
        train.split(validation_fraction, seed) if train.num_trajectories > 1 else (train, None)
    )
    fitted: dict[str, Peer] = {}
    results: dict[str, PeerEvaluation] = {}
    for name in names:
        kwargs = dict((options or {}).get(name, {}))
        if name == "sindyc-fl" and isinstance(fitted.get("sindyc"), SINDYc) and not kwargs:
            # The same identified model as the sindyc block, linearized: no second fit.
            peer: Peer = SINDYcLinearization(identified=fitted["sindyc"])
        else:
            peer = make_peer(name, **kwargs)
        try:
            peer.fit(fit_part, validation, log)
        except (MissingExtra, UnsupportedData) as exc:
            if on_missing_extra is None:
                raise
            on_missing_extra(name, str(exc))
            continue
        fitted[name] = peer
        if log is not None:
            log(f"{name}: predicting {test.num_trajectories} test trajectories")
        results[name] = evaluate_peer(peer, test, horizons, system)
    return results
