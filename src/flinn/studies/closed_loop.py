"""The paper's section V: a linear loop designed on the learned (A, B), run on the true system."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..evaluation.closed_loop import closed_loop_study, plot_closed_loop
from ..models import FLNet
from .context import StudyContext

__all__ = ["CLOSED_LOOP_SECONDS", "closed_loop_regulation_study"]

#: Length of each closed-loop run, seconds.
CLOSED_LOOP_SECONDS = 4.0


def closed_loop_regulation_study(ctx: StudyContext, model: FLNet) -> dict[str, Any]:
    """The paper's section V: v = 0 against pole placement, regulation to the origin from
    starts in half the training box. Returns the ``closed_loop`` block of metrics.json."""
    system = ctx.system
    x_eq = np.zeros(system.n)
    poles_s = -10.0 * (1.0 + 0.2 * np.arange(system.n))  # continuous-time, 1/s
    low, high = (np.asarray(b) for b in system.initial_box)
    x0 = np.random.default_rng(5).uniform(0.5 * low, 0.5 * high, size=(6, system.n))
    # The ball: 5 % of the largest half-width of the training box (0.5 for C1's +-10).
    radius = 0.05 * float(np.max(high - low) / 2)
    out: dict[str, Any] = {
        "x_eq": x_eq.tolist(),
        "poles_continuous": poles_s.tolist(),
        "poles_discrete": None,  # the study's own conversion, below
        "radius": radius,
        "duration_s": CLOSED_LOOP_SECONDS,
        "initial_states": x0.tolist(),
    }
    # Runs that blow up are marked (NaN from then on, never converged) so the others show.
    study = closed_loop_study(
        model,
        system,
        x_eq,
        None,
        x0,
        duration=CLOSED_LOOP_SECONDS,
        radius=radius,
        on_blowup="mark",
        poles_per_second=poles_s,
    )
    out["poles_discrete"] = np.real(study.poles).tolist()
    out["diverged_v0"] = study.before.diverged.tolist()
    out["diverged_K"] = study.after.diverged.tolist()
    # JSON has no infinity: a run that never settles is recorded as null.
    out["convergence_time_v0_s"] = [
        None if np.isinf(t) else float(t) for t in study.convergence_before
    ]
    out["convergence_time_K_s"] = [
        None if np.isinf(t) else float(t) for t in study.convergence_after
    ]
    out["K"] = study.K.tolist()
    ctx.figure(
        "closed_loop",
        plot_closed_loop(
            study,
            list(system.state_names),
            ctx.figure_path("closed_loop"),
            list(system.state_units),
        ),
    )
    return out
