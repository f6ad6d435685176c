"""The paper's L4 study: the same training with and without the det A term."""

from __future__ import annotations

import dataclasses
from typing import Any

from ..data import Dataset
from ..evaluation.evaluate import evaluate_model
from ..evaluation.plots import plot_error_curves
from ..training import TrainingResult
from .context import StudyContext, compare

__all__ = ["L4_WEIGHT", "l4_study"]

#: a4 of the run with L4.
L4_WEIGHT = 0.1


def l4_study(
    ctx: StudyContext,
    train: Dataset,
    test: Dataset,
    horizons: list[float],
    reference: TrainingResult | None = None,
) -> dict[str, Any]:
    """Train with ``a4 = L4_WEIGHT`` and without (same seed, data and budget, so only a4
    differs); compare on ``test``. ``reference``: the training without L4 when it is done
    already (default: :meth:`StudyContext.reference`). Returns the ``l4`` block of
    metrics.json."""
    without = reference or ctx.reference(train)
    base = ctx.study_config()
    with_l4 = ctx.train(
        "l4-with", train, base.replace(loss=dataclasses.replace(base.loss, a4=L4_WEIGHT))
    )
    ev_with = evaluate_model(with_l4.model, test, None, horizons)
    ev_without = evaluate_model(without.model, test, None, horizons)
    ctx.figure(
        "l4",
        plot_error_curves(
            {"with L4": ev_with.learned_curve, "without L4": ev_without.learned_curve},
            ctx.state_names,
            ctx.figure_path("l4"),
            ctx.state_units,
            title=f"{ctx.system.name.upper()}: learned model trained with L4 (a4 = {L4_WEIGHT})"
            " and without, same data, seed and budget",
        ),
    )
    return {
        "a4": L4_WEIGHT,
        "eigenvalues_A_with": with_l4.model.linear.eigenvalues(),
        "eigenvalues_A_without": without.model.linear.eigenvalues(),
        **compare("with", ev_with.learned, "without", ev_without.learned),
    }
