"""Figures (PNG and PDF) with matplotlib; imported lazily so import flinn stays light."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..data import Dataset
from .metrics import ErrorCurve
from .single_step import SingleStepSlice

__all__ = [
    "axis_label",
    "colormap",
    "new_figure",
    "plot_dataset",
    "plot_error_curves",
    "plot_single_step",
    "save_figure",
]

#: The paper's colours: green for the learned solution, red for the analytic one.
METHOD_COLORS = {"learned": "tab:green", "analytic": "tab:red"}
#: Colours of other methods (peers), in order: none of them is learned's or analytic's.
OTHER_COLORS = (
    "tab:blue",
    "tab:orange",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:gray",
    "tab:olive",
    "tab:cyan",
)


def new_figure(  # noqa: ANN201 - matplotlib's types
    rows: int,
    cols: int = 1,
    figsize: tuple[float, float] = (7, 4),
    layout: str | None = None,
    **options,  # noqa: ANN003
):
    """A matplotlib ``Figure`` (``layout``: None, "constrained"...) and its axes
    (``Figure.subplots`` ``options``).

    The figure is not registered with pyplot, and the caller's matplotlib backend is never
    changed: saving renders through the Agg canvas whatever the backend in force.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout=layout)
    return fig, fig.subplots(rows, cols, **options)


def colormap(name: str):  # noqa: ANN201 - matplotlib's Colormap
    """A named matplotlib colormap (``"tab10"``...)."""
    import matplotlib

    return matplotlib.colormaps[name]


def axis_label(name: str, unit: str) -> str:
    """``"name (unit)"``, or the name alone when there is no unit."""
    return f"{name} ({unit})" if unit else name


def save_figure(fig, path: str | Path) -> list[Path]:  # noqa: ANN001
    """Write ``fig`` as ``path``.png and ``path``.pdf (folders made); returns both paths."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    outputs = [path.with_suffix(".png"), path.with_suffix(".pdf")]
    for out in outputs:
        fig.savefig(out, dpi=150, bbox_inches="tight")
    return outputs


def plot_dataset(
    dataset: Dataset,
    path: str | Path,
    count: int = 5,
    state_units: Sequence[str] | None = None,
    title: str | None = None,
) -> list[Path]:
    """States and inputs (one axis per input) of the first ``count`` trajectories over time;
    returns files written."""
    n, m = dataset.n, dataset.m
    units = list(state_units) if state_units is not None else [""] * n
    fig, axes = new_figure(n + m, 1, figsize=(7, 1.8 * (n + m)), sharex=True)
    for i in range(min(count, dataset.num_trajectories)):
        traj = dataset.trajectory(i)
        u = np.asarray(traj.u).reshape(len(traj.times), m)
        for j in range(n):
            axes[j].plot(traj.times, traj.x[:, j], lw=1, color=f"C{i}")
        for j in range(m):
            axes[n + j].plot(traj.times, u[:, j], lw=1, color=f"C{i}")
    for j, name in enumerate(dataset.state_names):
        axes[j].set_ylabel(axis_label(name, units[j]))
    for j in range(m):
        axes[n + j].set_ylabel("u" if m == 1 else f"u{j + 1}")
    axes[-1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title or f"{dataset.system or 'dataset'}: first {count} trajectories")
    return save_figure(fig, Path(path))


def plot_error_curves(
    curves: Mapping[str, ErrorCurve],
    state_names: Sequence[str],
    path: str | Path,
    state_units: Sequence[str] | None = None,
    title: str = "",
    log_scale: bool = True,
    bands: bool = True,
) -> list[Path]:
    """Mean (and, with ``bands``, a ±1 std band) of |x_hat_i(t) - x_i(t)| per state, one line
    per method; "learned" and "analytic" keep their colours, others take :data:`OTHER_COLORS`."""
    n = len(state_names)
    units = list(state_units) if state_units is not None else [""] * n
    fig, axes = new_figure(n, 1, figsize=(7, 2.0 * n), sharex=True, squeeze=False)
    others = itertools.cycle(OTHER_COLORS)
    for label, curve in curves.items():
        color = METHOD_COLORS.get(label) or next(others)
        # Sample 0 has zero error by construction: leave it off a log axis.
        first = 1 if log_scale else 0
        t = curve.times[first:]
        for j in range(n):
            ax = axes[j, 0]
            mean, std = curve.mean[first:, j], curve.std[first:, j]
            ax.plot(t, mean, color=color, label=f"{label} (mean)")
            if not bands:
                continue
            # A log axis cannot show mean - std <= 0: the band's floor is then mean / 10.
            low = np.maximum(mean - std, mean / 10) if log_scale else mean - std
            band = "±1 std" + (", floor mean/10" if log_scale else "")
            ax.fill_between(
                t, low, mean + std, color=color, alpha=0.2, lw=0, label=f"{label} ({band})"
            )
    for j, name in enumerate(state_names):
        ax = axes[j, 0]
        ax.set_ylabel(f"|error {axis_label(name, units[j])}|")
        ax.grid(alpha=0.3, which="both")
        if log_scale:
            ax.set_yscale("log")
    if bands:
        axes[0, 0].legend(loc="lower right", fontsize=8)
    else:  # many methods: the legend beside the plots, not over them
        axes[0, 0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    return save_figure(fig, Path(path))


def plot_single_step(
    slices: Sequence[SingleStepSlice],
    state_names: Sequence[str],
    path: str | Path,
    state_units: Sequence[str] | None = None,
    title: str = "",
) -> list[Path]:
    """One panel per slice: ||x_hat(T) - x(T)|| against the swept state, a line per fixed value."""
    units = list(state_units) if state_units is not None else [""] * len(state_names)
    fig, axes = new_figure(len(slices), 1, figsize=(7, 2.8 * len(slices)), squeeze=False)
    for ax, sl in zip(axes[:, 0], slices, strict=True):
        fixed_name = state_names[sl.fixed_state]
        for value, row in zip(sl.fixed_values, sl.errors, strict=True):
            ax.plot(sl.varied_values, row, label=f"{fixed_name} = {value:.3g}")
        ax.set_xlabel(axis_label(state_names[sl.varied_state], units[sl.varied_state]))
        ax.set_ylabel(f"||x_hat(T) - x(T)||, T = {sl.dt * 1e3:g} ms")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, Path(path))
