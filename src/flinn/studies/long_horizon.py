"""The paper's Figs. 3-6: long-horizon error on fresh test trajectories, and the single step."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..data import Dataset
from ..evaluation.evaluate import evaluate_model
from ..evaluation.plots import plot_dataset, plot_error_curves, plot_single_step
from ..evaluation.single_step import single_step_on_box, single_step_slice
from ..models import FLNet
from .context import StudyContext, compare

__all__ = ["long_horizon_study", "training_data_figure"]


def training_data_figure(ctx: StudyContext, train: Dataset) -> None:
    """A look at the first training trajectories and their multi-sine input."""
    ctx.figure(
        "training_data",
        plot_dataset(
            train,
            ctx.figure_path("training_data"),
            state_units=ctx.state_units,
            title=f"{ctx.system.name.upper()}: first 5 of {train.num_trajectories} training "
            "trajectories (multi-sine input)",
        ),
    )


def long_horizon_study(
    ctx: StudyContext, model: FLNet, test: Dataset, horizons: list[float]
) -> dict[str, dict[str, Any]]:
    """Learned vs the analytic baseline (uncertain model) on ``test``; single-step errors.

    Returns the ``long_horizon`` and ``single_step`` blocks of metrics.json.
    """
    system, name = ctx.system, ctx.system.name.upper()
    ctx.say(f"[{system.name}] long-horizon evaluation on {test.num_trajectories} test trajectories")
    ev = evaluate_model(model, test, system, horizons)
    # The test inputs' largest magnitude (per input where there are several).
    u_max = float(np.abs(test.u).max()) if test.m == 1 else np.abs(test.u).max(axis=(0, 1))
    box = single_step_on_box(model, system, u_max=u_max, seed=1)
    long_horizon = {
        **compare("learned", ev.learned, "analytic", ev.analytic.stats),
        "analytic_model": "uncertain",
        "analytic_unconverged_samples": ev.analytic.unconverged,
        # evaluate_analytic's "auto": adaptive where f and g are smooth.
        "analytic_integrator": "adaptive DOP853, rtol 1e-10"
        if system.smooth
        else "fixed-step RK4, 20 sub-steps per sample: the friction is discontinuous",
    }
    single_step = {
        "test_trajectories": {
            "mean_abs_error": ev.single_step.mean.tolist(),
            "samples": ev.single_step.count,
        },
        "initial_box": {
            "mean_abs_error": box.mean.tolist(),
            "samples": box.count,
        },
    }
    ctx.curves.update(learned=ev.learned_curve, analytic=ev.analytic.curve)
    ctx.figure(
        "long_horizon",
        plot_error_curves(
            {"learned": ev.learned_curve, "analytic": ev.analytic.curve},
            ctx.state_names,
            ctx.figure_path("long_horizon"),
            ctx.state_units,
            title=f"{name}: |x_hat - x| on {test.num_trajectories} test "
            "trajectories (mean, ±1 std) - learned vs analytic (uncertain model)",
        ),
    )
    slices = [
        single_step_slice(model, system, 0, 1, u_max=u_max),
        single_step_slice(model, system, 1, 0, u_max=u_max),
    ]
    ctx.figure(
        "single_step",
        plot_single_step(
            slices,
            ctx.state_names,
            ctx.figure_path("single_step"),
            ctx.state_units,
            title=f"{name}: single-step error on the training box (other states 0, random u)",
        ),
    )
    return {"long_horizon": long_horizon, "single_step": single_step}
