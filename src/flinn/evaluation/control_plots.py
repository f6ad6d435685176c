"""Figures of the closed-loop benchmark: learned against analytic state and input traces."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import FlinnError
from .control_benchmark import ControlBenchmark, ScenarioResult

__all__ = ["plot_benchmark"]

_STYLE = {
    "learned": {"color": "tab:blue", "lw": 1.4, "ls": "-"},
    "analytic_exact": {"color": "0.25", "lw": 1.0, "ls": "--"},
    "analytic_wrong": {"color": "tab:red", "lw": 1.0, "ls": ":"},
}


def plot_benchmark(
    bench: ControlBenchmark,
    scenario: str,
    state_names: Sequence[str] | None = None,
    count: int = 4,
) -> Any:
    """State and input traces of one scenario: learned vs analytic, the first ``count``
    starts. Returns a ``matplotlib.figure.Figure`` (save it with ``fig.savefig``)."""
    from matplotlib.figure import Figure

    found = [s for s in bench.scenarios if s.name == scenario]
    if not found:
        names = [s.name for s in bench.scenarios]
        raise FlinnError(f"scenario must be one of {names}, got {scenario!r}")
    sc = found[0]
    first = next(iter(sc.runs.values()))
    n = first.x.shape[2]
    names = list(state_names) if state_names is not None else [f"x{i + 1}" for i in range(n)]
    shown = min(count, first.x.shape[0])
    m = first.u.shape[2] if first.u.ndim == 3 else 1  # one input axis per input
    fig = Figure(figsize=(8.0, 1.9 * (n + m)), layout="constrained")
    axes = fig.subplots(n + m, 1, sharex=True)
    for j in range(n):
        ax = axes[j]
        target = sc.reference[:, j] if sc.reference is not None else None
        half = bench.radius * bench.width[j]
        if target is None:
            ax.axhspan(sc.x_target[j] - half, sc.x_target[j] + half, color="tab:green", alpha=0.15)
        else:
            ax.plot(first.times, target, color="tab:green", lw=2.5, alpha=0.4, label="reference")
        for key, res in sc.runs.items():
            style = _STYLE.get(key, {})
            for i in range(shown):
                label = None
                if j == 0 and i == 0:
                    s = sc.metrics[key].summary()
                    t = s["settling_time_median_s"]
                    label = f"{key} (settled {s['settled_fraction']:.0%}, median " + (
                        f"{t:.2f} s)" if t is not None else "never)"
                    )
                ax.plot(res.times, res.x[i, :, j], label=label, **style)
        ax.set_ylabel(names[j])
        ax.grid(alpha=0.3)
    _plot_inputs(axes[n:], sc, bench, shown)
    axes[0].legend(loc="upper right", fontsize=7)
    fig.suptitle(
        f"{bench.system}: {scenario}, target {np.round(sc.x_target, 3).tolist()}, "
        f"ZOH dt = {bench.dt:g} s, ball {bench.radius:.0%} of box width",
        fontsize=9,
    )
    return fig


def _plot_inputs(axes: Any, sc: ScenarioResult, bench: ControlBenchmark, shown: int) -> None:
    """One axis per input ``u_j`` with its saturation bounds (one input: ``u``)."""
    for j, ax in enumerate(axes):
        for key, res in sc.runs.items():
            u = res.u.reshape(*res.u.shape[:2], -1)  # (N, K+1, m)
            for i in range(shown):
                ax.plot(res.times[:-1], u[i, :-1, j], **_STYLE.get(key, {}))
        for side in bench.u_bounds:
            bound = float(np.ravel(side)[j])
            if math.isfinite(bound):
                ax.axhline(bound, color="k", lw=0.6, alpha=0.5)
        ax.set_ylabel(f"u{j + 1}" if len(axes) > 1 else "u")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
