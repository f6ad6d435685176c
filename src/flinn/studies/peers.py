"""Peers (DMDc, EDMDc, SINDYc...) on the long-horizon study's test trajectories (beyond the paper).

Each peer of :mod:`flinn.evaluation.peers` is fit on the main model's training data, with its
hyper-parameters chosen on a validation split of that data only (the split flinn's trainer
makes), and judged on the same fresh test trajectories and horizons as the learned model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..data import Dataset
from ..evaluation.peers import PeerEvaluation, evaluate_peers, peer_names
from ..evaluation.peers.rollout import GUARD_FACTOR
from ..evaluation.plots import plot_error_curves
from .context import StudyContext

__all__ = [
    "VALIDATION_FRACTION",
    "VALIDATION_SEED",
    "PeerFits",
    "fit_peers",
    "peers_block",
    "peers_study",
]

#: The validation split of the training trajectories (flinn's trainer's defaults).
VALIDATION_FRACTION = 0.2
VALIDATION_SEED = 0


@dataclass(frozen=True)
class PeerFits:
    """Every peer fitted and judged, before its figure and JSON (:func:`peers_block`).

    Attributes:
        names: the peers asked for, in order.
        results: the evaluation of each peer that ran.
        skipped: why each other peer did not run (its optional extra is missing...).
        training_trajectories, test_trajectories: the data sizes.
    """

    names: list[str]
    results: dict[str, PeerEvaluation]
    skipped: dict[str, str]
    training_trajectories: int
    test_trajectories: int


def peers_study(
    ctx: StudyContext,
    train: Dataset,
    test: Dataset,
    horizons: list[float],
    names: Sequence[str] | None = None,
    options: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """Fit every peer (default: the whole registry) on ``train``, judge it on ``test``.

    ``options`` maps a peer's name to constructor options (e.g. a smaller ``grid``). Peers
    that need the true system (``sindyc-fl``) get ``ctx.system``, as the analytic baseline
    does. Returns the ``peers`` block of metrics.json: the split, the blow-up guard, and under
    ``models`` one
    block per peer, either :meth:`~flinn.evaluation.peers.PeerEvaluation.to_json`'s (the
    ``learned`` block's keys, computed over the trajectories that did not blow up, plus
    ``blown_up_fraction``, ``fit_seconds``, ``selection_seconds``, ``predict_seconds`` and
    ``hyperparameters``) with ``skipped`` None, or ``{"skipped": reason}`` for a peer whose
    optional extra is missing.
    """
    return peers_block(ctx, fit_peers(ctx, train, test, horizons, names, options))


def fit_peers(
    ctx: StudyContext,
    train: Dataset,
    test: Dataset,
    horizons: list[float],
    names: Sequence[str] | None = None,
    options: Mapping[str, Mapping[str, Any]] | None = None,
) -> PeerFits:
    """The work of :func:`peers_study` (same arguments): every peer fitted and judged."""
    names = list(peer_names() if names is None else names)
    ctx.say(
        f"[{ctx.system.name}] peers: fitting {', '.join(names)} on "
        f"{train.num_trajectories} training trajectories"
    )
    skipped: dict[str, str] = {}

    def skip(name: str, reason: str) -> None:
        ctx.say(f"[{ctx.system.name}] skipping {name}: {reason}")
        skipped[name] = reason

    results = evaluate_peers(
        names,
        train,
        test,
        horizons,
        ctx.system,
        validation_fraction=VALIDATION_FRACTION,
        seed=VALIDATION_SEED,
        on_missing_extra=skip,
        options=options,
        log=lambda line: ctx.say(f"[{ctx.system.name}] {line}"),
    )
    return PeerFits(names, results, skipped, train.num_trajectories, test.num_trajectories)


def peers_block(ctx: StudyContext, fits: PeerFits) -> dict[str, Any]:
    """The ``peers`` block of metrics.json from ``fits``, and the figure of every method's
    error (beside ``ctx.curves``, the long-horizon study's learned and analytic curves)."""
    _peers_figure(ctx, fits.results, fits.test_trajectories)
    models = {
        name: {"skipped": fits.skipped[name]}
        if name in fits.skipped
        else {**fits.results[name].to_json(), "skipped": None}
        for name in fits.names
    }
    return {
        "training_trajectories": fits.training_trajectories,
        "validation_fraction": VALIDATION_FRACTION,
        "validation_seed": VALIDATION_SEED,
        "test_trajectories": fits.test_trajectories,
        # A rollout is blown up once |x_i| exceeds this many times the training max |x_i|.
        "guard_factor": GUARD_FACTOR,
        "models": models,
    }


def _peers_figure(
    ctx: StudyContext, results: Mapping[str, PeerEvaluation], test_trajectories: int
) -> None:
    """Mean |error| over time of the learned model, the analytic baseline and every peer
    (``name*``: over the test trajectories that did not blow up)."""
    peers = {
        (name if r.blown_up_fraction == 0 else f"{name}*"): r.curve
        for name, r in results.items()
        if r.curve is not None
    }
    if not peers:
        return
    ctx.figure(
        "peers",
        plot_error_curves(
            {**ctx.curves, **peers},
            ctx.state_names,
            ctx.figure_path("peers"),
            ctx.state_units,
            title=f"{ctx.system.name.upper()}: mean |x_hat - x| on {test_trajectories} test "
            "trajectories, every method (* blow-ups left out)",
            bands=False,
        ),
    )
