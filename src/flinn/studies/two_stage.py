"""The paper's Remark 3: two-stage training (gamma on zero-input data first) against joint."""

from __future__ import annotations

from typing import Any

from ..data import Dataset
from ..evaluation.evaluate import evaluate_model
from ..training import TrainingResult
from ..training.zero_input import simulate_zero_input
from .context import StudyContext, compare

__all__ = ["ZERO_INPUT_SEED", "two_stage_study"]

#: Seed of the zero-input trajectories (other than the training and test seeds).
ZERO_INPUT_SEED = 7919


def two_stage_study(
    ctx: StudyContext,
    train: Dataset,
    test: Dataset,
    horizons: list[float],
    reference: TrainingResult | None = None,
) -> dict[str, Any]:
    """Two-stage and joint training at the study budget, compared on ``test``. ``reference``:
    the joint training when it is done already (default: :meth:`StudyContext.reference`).
    Returns the ``two_stage`` block of metrics.json."""
    zero = simulate_zero_input(ctx.system, like=train, seed=ZERO_INPUT_SEED)
    joint = reference or ctx.reference(train)
    staged = ctx.train("two-stage", train, ctx.study_config(strategy="two-stage"), zero)
    return {
        **compare(
            "two_stage",
            evaluate_model(staged.model, test, None, horizons).learned,
            "joint",
            evaluate_model(joint.model, test, None, horizons).learned,
        ),
        "zero_input_trajectories": zero.num_trajectories,
    }
