"""The paper's noise study: training and test data with measurement or process noise."""

from __future__ import annotations

from typing import Any

from ..evaluation.noise import NOISE_KINDS, compare_under_noise, noisy_set
from ..evaluation.plots import plot_error_curves
from .context import TEST_SEED, StudyContext, compare

__all__ = ["NOISE_VARIANCE", "noise_study"]

#: Variance of the noise, per sample, in state units squared.
NOISE_VARIANCE = 0.05


def noise_study(ctx: StudyContext, horizons: list[float]) -> dict[str, Any]:
    """For each noise kind: train on noisy data, judge against the true state next to the
    analytic baseline with the exact model. Returns the ``noise`` block of metrics.json."""
    out: dict[str, Any] = {"variance": NOISE_VARIANCE}
    paper, name = ctx.paper, ctx.system.name.upper()
    for index, kind in enumerate(NOISE_KINDS):
        sizes = (paper.duration, paper.rate)
        train = noisy_set(
            ctx.system, kind, NOISE_VARIANCE, paper.trajectories, *sizes, seed=10 + index
        )
        test = noisy_set(
            ctx.system,
            kind,
            NOISE_VARIANCE,
            ctx.budget.test_trajectories,
            *sizes,
            seed=TEST_SEED + 10 + index,
        )
        result = ctx.train(f"noise-{kind}", train.dataset, ctx.study_config())
        cmp = compare_under_noise(result.model, ctx.system, test, horizons)
        out[kind] = {
            **compare("learned", cmp.learned, "analytic", cmp.analytic),
            "analytic_model": "exact",
            "training_seconds": result.seconds,
        }
        ctx.figure(
            f"noise_{kind}",
            plot_error_curves(
                {"learned": cmp.learned_curve, "analytic": cmp.analytic_curve},
                ctx.state_names,
                ctx.figure_path(f"noise_{kind}"),
                ctx.state_units,
                title=f"{name}: {kind} noise (variance {NOISE_VARIANCE}), "
                "error against the true state; analytic with the exact model",
            ),
        )
    return out
