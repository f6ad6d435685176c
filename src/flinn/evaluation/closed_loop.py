"""Closed-loop runs of the true system under a sampled-data controller (the paper's Fig. 8).

The controller is evaluated on the state sampled at ``k dt`` and its input held over
``[k dt, (k + 1) dt)`` (zero-order hold); the *true* nonlinear system is integrated in between
with :func:`flinn.simulate.rk4` (with :func:`flinn.simulate.rk4_step` for a system with
``m >= 2`` inputs, whose inputs are ``(N, m)``). This is how a controller designed on the
learned discrete linear model at period ``dt`` is meant to run (see :mod:`flinn.feedback`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..dither import DITHER_BAND_HZ, dither_schedule
from ..errors import ArgumentError, ControlError, FlinnError
from ..feedback import LinearizingController, place_gain
from ..feedback.design import discrete_poles
from ..plants import as_plant, split_at_wraps
from ..simulate import sampling_periods
from ..systems.base import ControlAffineSystem

__all__ = [
    "ClosedLoopDiverged",
    "ClosedLoopResult",
    "ClosedLoopStudy",
    "closed_loop_study",
    "dithered_closed_loop_data",
    "convergence_time",
    "settling_times",
    "plant_logs",
    "plot_closed_loop",
    "simulate_closed_loop",
]

Controller = Callable[[Tensor], Tensor]
_NORMS = {"inf": np.inf, "2": 2, "1": 1}


class ClosedLoopDiverged(FlinnError, FloatingPointError):
    """The closed loop's state (or the controller's input) became NaN or inf."""


@dataclass(frozen=True)
class ClosedLoopResult:
    """Sampled closed-loop trajectories, numpy float64.

    Attributes:
        times: sample times ``k * dt``, seconds, ``(K+1,)``.
        x: true states, ``(N, K+1, n)``.
        u: inputs applied (held) from each sample time, ``(N, K+1)`` (``(N, K+1, m)`` for a
            system with ``m >= 2`` inputs); the last is the controller's value at the final
            state, never applied. A trajectory that blew up (``on_blowup="mark"``) is NaN in
            ``x`` and ``u`` from then on.
        out_of_domain: ``(N, K+1)`` bool, the controller's trust-region flag at each sample
            (state outside the training box or an input outside the training range), or None
            for a controller without ``last_flags``.
        saturated: ``(N, K+1)`` bool, the controller clipped its input (``(N, K+1, m)``, per
            input, for ``m >= 2``), or None.
    """

    times: np.ndarray
    x: np.ndarray
    u: np.ndarray
    out_of_domain: np.ndarray | None = None
    saturated: np.ndarray | None = None

    @property
    def dt(self) -> float:
        """Sampling (hold) period, seconds."""
        return float(self.times[1] - self.times[0])

    @property
    def diverged(self) -> np.ndarray:
        """``(N,)`` bool: the trajectory blew up (NaN from then on, ``on_blowup="mark"``)."""
        return ~np.isfinite(self.x[:, -1]).all(axis=1)


# Long: 30 lines of docstring (the public contract); the loop's closures share its arrays.
def simulate_closed_loop(
    system: Any,
    controller: Controller,
    x0: Tensor | np.ndarray,
    duration: float,
    dt: float | None = None,
    substeps: int = 10,
    on_blowup: str = "raise",
) -> ClosedLoopResult:
    """Run the true ``system`` (or any plant) under ``controller`` at period ``dt``.

    At each sample ``k`` the controller sees the current true state ``x[k]`` (batched) and
    returns ``u[k]``, which the plant holds for one period (zero-order hold) to ``x[k+1]``:
    a built-in system integrates ``x' = f(x) + g(x) u[k]`` with ``substeps`` RK4 steps
    (:class:`~flinn.plants.SystemPlant`).

    Args:
        system: the true control-affine system (one input or ``m >= 2``), or
            a :class:`~flinn.plants.Plant` (a gymnasium environment, a user's model), which
            must step at ``dt``.
        controller: ``controller(x)`` for float64 ``x`` ``(M, n)`` returns ``u`` ``(M,)``
            (``(M, m)`` for ``m >= 2`` inputs), e.g. a
            :class:`~flinn.feedback.LinearizingController`.
        x0: initial states ``(N, n)``.
        duration: run length, seconds; a whole number of periods.
        dt: hold period, seconds; default ``controller.dt``. A different ``dt`` from the
            controller's is refused: its poles were placed for its own period.
        substeps: RK4 steps per period (a built-in system).
        on_blowup: what to do when a trajectory's state or input becomes NaN or inf:
            ``"raise"`` (stop there with :class:`ClosedLoopDiverged`) or ``"mark"`` (that
            trajectory's ``x`` and ``u`` are NaN from then on, the others run to the end;
            :func:`convergence_time` gives it ``inf``).

    Raises:
        ClosedLoopDiverged: with ``on_blowup="raise"``, a state or an input became NaN or
            inf (names the trajectories and the period).
        FlinnError: bad ``x0``, ``duration``, ``dt`` or ``on_blowup``, ``u`` of the wrong
            shape, or a plant at another period (:class:`~flinn.errors.PlantError`).
    """
    if on_blowup not in ("raise", "mark"):
        raise FlinnError(f"on_blowup must be 'raise' or 'mark', got {on_blowup!r}")
    dt = _loop_period(controller, dt)
    steps = sampling_periods(duration, dt)
    plant = as_plant(system, dt, substeps)
    x_start = _initial_states(x0, plant.n)
    count, m = x_start.shape[0], plant.m
    u_shape = (count, m) if m > 1 else (count,)
    xs = np.full((count, steps + 1, plant.n), np.nan)
    us = np.full((count, steps + 1, *u_shape[1:]), np.nan)
    if callable(getattr(controller, "reset", None)):
        controller.reset(count)
    flagged = getattr(controller, "last_flags", False) is not False
    out_dom = np.zeros((count, steps + 1), dtype=bool) if flagged else None
    sat = np.zeros((count, steps + 1, *u_shape[1:]), dtype=bool) if flagged else None

    def blew_up(k: int, which: np.ndarray, what: str) -> None:
        if on_blowup == "raise":
            rows = np.flatnonzero(which)
            raise ClosedLoopDiverged(
                f"closed loop on {plant.name!r}: trajectories {rows.tolist()[:10]} (of {count}) "
                f"{what} in the period [{k * dt:.6g}, {(k + 1) * dt:.6g}] s; |x| was up to "
                f"{float(np.abs(xs[rows, k]).max()):.3g} at its start"
            )

    def control(x: np.ndarray, alive: np.ndarray, k: int) -> np.ndarray:
        # The controller always sees all `count` loops (its internal state, e.g. an
        # integrator, is per loop); a loop that blew up is shown its finite initial state
        # and its input ignored.
        shown = torch.as_tensor(np.where(alive[:, None], x, x_start))
        u = torch.as_tensor(controller(shown), dtype=torch.float64).detach()
        if u.shape != u_shape:
            raise FlinnError(f"controller(x) must return shape {u_shape}, got {tuple(u.shape)}")
        flags = getattr(controller, "last_flags", None)
        if flags is not None and out_dom is not None and sat is not None:
            out_dom[alive, k] = np.asarray(flags.out_of_domain)[alive]
            sat[alive, k] = np.asarray(flags.saturated)[alive]
        return u.numpy().reshape(count, m)

    x = plant.reset(x_start)
    alive = np.isfinite(x).all(axis=1)
    xs[alive, 0] = x[alive]
    for k in range(steps + 1):
        if not alive.any():
            break
        u = control(x, alive, k)
        bad = alive & ~np.isfinite(u).all(axis=1)
        if bad.any():
            blew_up(k, bad, "got a non-finite input from the controller")
            alive = alive & ~bad
        us[alive, k] = u[alive].reshape(-1, *u_shape[1:])
        if k == steps or not alive.any():
            break
        x = plant.step(np.where(alive[:, None], u, 0.0))
        bad = alive & ~np.isfinite(x).all(axis=1)
        if bad.any():
            blew_up(k, bad, "blew up (NaN/inf)")
            alive = alive & ~bad
        xs[alive, k + 1] = x[alive]
    return ClosedLoopResult(
        times=np.arange(steps + 1) * float(dt),
        x=xs,
        u=us,
        out_of_domain=out_dom,
        saturated=sat,
    )


def _loop_period(controller: Controller, dt: float | None) -> float:
    """The loop's period, seconds: ``dt``, else the controller's; refused where the two
    differ (the controller's poles were placed for its own period)."""
    own_dt = getattr(controller, "dt", None)
    if dt is None:
        if own_dt is None:
            raise FlinnError("dt is required for a controller without a dt attribute")
        return float(own_dt)
    if own_dt is not None and not math.isclose(dt, own_dt, rel_tol=1e-9):
        raise ControlError(
            f"simulating with dt = {dt:g} s but the controller was designed at "
            f"dt = {own_dt:g} s: its poles do not hold at this period"
        )
    return dt


def _initial_states(x0: Tensor | np.ndarray, n: int) -> np.ndarray:
    """``x0`` as a float64 copy (N, n), refused unless finite with N >= 1."""
    x_start = torch.as_tensor(x0, dtype=torch.float64).detach().clone().numpy()
    if x_start.ndim != 2 or x_start.shape[1] != n or x_start.shape[0] < 1:
        raise FlinnError(f"x0 must have shape (N, {n}), got {tuple(x_start.shape)}")
    if not np.isfinite(x_start).all():
        raise FlinnError("x0 must be finite")
    return x_start


def convergence_time(
    result: ClosedLoopResult,
    x_eq: Sequence[float] | np.ndarray,
    radius: float,
    norm: str = "inf",
) -> np.ndarray:
    """First sample time after which each trajectory stays within ``radius`` of ``x_eq``.

    The time ``t_k`` of the first sample of the final stretch with
    ``||x[k] - x_eq|| <= radius`` ("inf": max-abs, "2": Euclidean, "1"); 0 if the whole
    run is inside; ``np.inf`` if the last sample is outside (never settled within the run).
    A run too short to show a trajectory leaving again reports it as settled.

    Returns:
        float64 ``(N,)``, seconds.
    """
    if norm not in _NORMS:
        raise FlinnError(f"norm must be one of {sorted(_NORMS)}, got {norm!r}")
    if not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
        raise FlinnError(f"radius must be a positive number, got {radius!r}")
    x = np.asarray(result.x, dtype=np.float64)
    eq = np.asarray(x_eq, dtype=np.float64).reshape(-1)
    if eq.shape != x.shape[-1:]:
        raise FlinnError(f"x_eq must have {x.shape[-1]} values, got {eq.shape[0]}")
    dist = np.linalg.norm(x - eq, ord=_NORMS[norm], axis=-1)  # (N, K+1)
    return settling_times(dist, radius, np.asarray(result.times, dtype=np.float64))


def settling_times(dist: np.ndarray, radius: float, times: np.ndarray) -> np.ndarray:
    """``(N,)``: the time of the first sample after which each loop's distance ``dist``
    ``(N, K+1)`` stays within ``radius`` (NaN counts as outside), s; inf where the last
    sample is outside."""
    outside = ~(dist <= radius)
    samples = outside.shape[1]
    # Index of the last sample outside the ball (-1 when there is none).
    last_out = samples - 1 - np.argmax(outside[:, ::-1], axis=1)
    last_out = np.where(outside.any(axis=1), last_out, -1)
    settled = last_out < samples - 1
    return np.where(settled, times[np.minimum(last_out + 1, samples - 1)], np.inf)


@dataclass(frozen=True)
class ClosedLoopStudy:
    """The paper's "before / after" experiment: ``v = 0`` against ``v = K (z - z_eq)``.

    Attributes:
        before: closed loop under ``u = alpha(x)`` (``v = 0``).
        after: closed loop under ``u = alpha(x) + beta(x) K (phi(x) - phi(x_eq))``.
        convergence_before, convergence_after: :func:`convergence_time` of each, ``(N,)`` s.
        K: the gain, ``(1, n)``.
        poles: the requested discrete poles ``(n,)``, the eigenvalues of the learned ``A + B K``.
        model_poles: eigenvalues of the learned ``A`` ``(n,)``, the ``v = 0`` loop's.
        x_eq: target state ``(n,)``.
        radius: radius of the convergence ball (``norm``).
        norm: the norm of the ball, "inf", "2" or "1".
    """

    before: ClosedLoopResult
    after: ClosedLoopResult
    convergence_before: np.ndarray
    convergence_after: np.ndarray
    K: np.ndarray  # noqa: N815
    poles: np.ndarray
    model_poles: np.ndarray
    x_eq: np.ndarray
    radius: float
    norm: str = "inf"


def closed_loop_study(
    model: Any,
    system: ControlAffineSystem,
    x_eq: Sequence[float] | np.ndarray,
    poles: Sequence[complex] | np.ndarray | None,
    x0: Tensor | np.ndarray,
    duration: float,
    radius: float,
    substeps: int = 10,
    norm: str = "inf",
    u_limit: float | None = None,
    on_blowup: str = "raise",
    *,
    poles_per_second: Sequence[complex] | np.ndarray | None = None,
) -> ClosedLoopStudy:
    """Run the true ``system`` from ``x0`` ``(N, n)`` under ``v = 0`` and under the placed
    gain, both through ``model`` and sampled at ``model.dt``.

    Args:
        model: a learned :class:`~flinn.models.FLNet`.
        system: the true system.
        x_eq: target state ``(n,)``.
        poles: ``n`` discrete poles for ``eig(A + B K)``; None with ``poles_per_second``,
            the same as continuous poles (1/s).
        x0: initial states ``(N, n)``.
        duration: seconds; radius, norm: the convergence ball.
        substeps, on_blowup, u_limit: see :func:`simulate_closed_loop` and
            :class:`~flinn.feedback.LinearizingController`; ``on_blowup="mark"`` keeps a
            study whose ``v = 0`` loop diverges (a learned ``A`` with a pole outside the
            unit circle) instead of stopping it.
    """
    eq = np.asarray(x_eq, dtype=np.float64).reshape(-1)
    poles = discrete_poles(poles, poles_per_second, float(model.dt))
    if poles is None:
        raise ControlError("closed_loop_study needs poles (discrete) or poles_per_second (1/s)")
    gain = place_gain(model, poles)
    free = LinearizingController(model, None, x_eq=eq, u_limit=u_limit)
    placed = LinearizingController(model, gain, x_eq=eq, u_limit=u_limit)
    before = simulate_closed_loop(
        system, free, x0, duration, substeps=substeps, on_blowup=on_blowup
    )
    after = simulate_closed_loop(
        system, placed, x0, duration, substeps=substeps, on_blowup=on_blowup
    )
    return ClosedLoopStudy(
        before=before,
        after=after,
        convergence_before=convergence_time(before, eq, radius, norm),
        convergence_after=convergence_time(after, eq, radius, norm),
        K=gain,
        poles=np.atleast_1d(np.asarray(poles)),
        model_poles=free.poles,
        x_eq=eq,
        radius=float(radius),
        norm=norm,
    )


def _format_poles(poles: np.ndarray) -> str:
    # Discrete poles crowd near 1 at small dt (exp(-1 dt) = 0.999 at 1 ms): 6 digits.
    def one(p: complex) -> str:
        p = complex(p)
        if p.imag == 0:
            return f"{p.real:.6g}"
        return f"{p.real:.6g}{p.imag:+.4g}j"

    return "[" + ", ".join(one(p) for p in np.atleast_1d(poles)) + "]"


def _summary(result: ClosedLoopResult, times: np.ndarray) -> str:
    """Legend text: median settling time, or how many never settle / diverge."""
    diverged = result.diverged
    unsettled = int((np.isinf(times) & ~diverged).sum())
    parts = [f"{int(diverged.sum())}/{len(times)} diverge"] if diverged.any() else []
    if unsettled:
        parts.append(f"{unsettled}/{len(times)} never settle")
    settled = times[np.isfinite(times) & ~diverged]
    if not parts:
        parts.append(f"median settle {np.median(settled):.3g} s")
    elif settled.size:
        parts.append(f"the rest median {np.median(settled):.3g} s")
    return ", ".join(parts)


def _limits(main: np.ndarray, other: np.ndarray) -> tuple[float, float] | None:
    """y-limits showing all of ``main`` and ``other`` up to one span of ``main`` beyond it,
    so that a diverging ``v = 0`` run does not flatten the controlled one."""
    main = main[np.isfinite(main)]
    other = other[np.isfinite(other)]
    if main.size == 0:
        return None
    lo, hi = float(main.min()), float(main.max())
    span = max(hi - lo, 1e-12 * (1.0 + abs(hi)))
    if other.size:
        lo = min(lo, max(float(other.min()), lo - span))
        hi = max(hi, min(float(other.max()), hi + span))
    pad = 0.05 * (hi - lo)
    return lo - pad, hi + pad


def plot_closed_loop(
    study: ClosedLoopStudy,
    state_names: Sequence[str],
    path: str | Path,
    state_units: Sequence[str] | None = None,
    count: int = 6,
    title: str | None = None,
) -> list[Path]:
    """States (and input) over time, without (grey, dashed) and with ``K`` (coloured).

    One colour per initial state, the first ``count`` trajectories; a shaded band marks the
    convergence ball ``x_eq_i +- radius`` per state, a dotted line each trajectory's
    convergence time with ``K``. The y-range follows the controlled runs (``v = 0`` runs
    that diverge leave the axes). Writes ``path`` as PNG and PDF; returns the files.
    """
    from .plots import axis_label, colormap, new_figure, save_figure

    n = study.x_eq.shape[0]
    if len(state_names) != n:
        raise FlinnError(f"state_names must have {n} entries, got {len(state_names)}")
    units = list(state_units) if state_units is not None else [""] * n
    if len(units) != n:
        raise FlinnError(f"state_units must have {n} entries, got {len(units)}")
    shown = min(int(count), study.before.x.shape[0])
    colors = colormap("tab10")
    fig, axes = new_figure(
        n + 1, 1, figsize=(7.5, 2.0 * (n + 1)), sharex=True, layout="constrained"
    )
    t_before, t_after = study.before.times, study.after.times
    # Axis limits follow the runs that stayed bounded, so one blow-up does not flatten the rest.
    calm = ~(study.before.diverged | study.after.diverged)[:shown]
    if not calm.any():
        calm = np.ones(shown, dtype=bool)
    for j in range(n):
        _plot_state(axes[j], study, j, shown, calm, axis_label(state_names[j], units[j]))
    ax_u = axes[n]
    for i in range(shown):
        ax_u.plot(t_before, study.before.u[i], ls="--", color="0.55", lw=1.0)
        ax_u.plot(t_after, study.after.u[i], color=colors(i % 10), lw=1.4)
    limits = _limits(study.after.u[calm], study.before.u[calm])
    if limits is not None:
        ax_u.set_ylim(*limits)
    ax_u.set_ylabel("u")
    ax_u.set_xlabel("time (s)")
    ax_u.grid(alpha=0.3)
    if np.isfinite(study.convergence_after).any():
        axes[0].plot([], [], color="0.3", ls=":", lw=0.8, label="settling time with K")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(title or _closed_loop_title(study), fontsize=9)
    return save_figure(fig, Path(path))


def _plot_state(
    ax: Any, study: ClosedLoopStudy, j: int, shown: int, calm: np.ndarray, label: str
) -> None:
    """State ``j`` of the first ``shown`` runs on ``ax``: the convergence ball, ``v = 0``
    (grey, dashed) and with ``K`` (coloured, dotted at its settling time), the y-range from
    the ``calm`` runs."""
    from .plots import colormap

    colors = colormap("tab10")
    ax.axhspan(
        study.x_eq[j] - study.radius,
        study.x_eq[j] + study.radius,
        color="tab:green",
        alpha=0.12,
        lw=0,
        label=f"convergence ball (radius {study.radius:g})" if j == 0 else None,
    )
    for i in range(shown):
        first = j == 0 and i == 0
        ax.plot(
            study.before.times,
            study.before.x[i, :, j],
            ls="--",
            color="0.55",
            lw=1.0,
            label=f"v = 0 ({_summary(study.before, study.convergence_before)})" if first else None,
        )
        ax.plot(
            study.after.times,
            study.after.x[i, :, j],
            color=colors(i % 10),
            lw=1.4,
            label=f"with K ({_summary(study.after, study.convergence_after)})" if first else None,
        )
        settle = study.convergence_after[i]
        if np.isfinite(settle) and settle > 0:
            ax.axvline(settle, color=colors(i % 10), ls=":", lw=0.8)
    limits = _limits(study.after.x[calm, :, j], study.before.x[calm, :, j])
    if limits is not None:
        ax.set_ylim(*limits)
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)


def _closed_loop_title(study: ClosedLoopStudy) -> str:
    """The default title: x_eq, the period, the poles with K (z and s) and without."""
    dt = study.after.dt
    return (
        f"closed loop to x_eq = {study.x_eq.tolist()}, ZOH at dt = {dt:g} s\n"
        f"with K: poles z = {_format_poles(study.poles)} "
        f"(s = {_format_poles(np.log(study.poles.astype(complex)) / dt)} 1/s); "
        f"v = 0: eig A = {_format_poles(study.model_poles)}"
    )


class _Dithered:
    """A controller plus a seeded multi-sine dither, clipped to the controller's bounds
    (floats, or ``(m,)`` arrays per input with a dither ``(N, K+1, m)``)."""

    def __init__(self, controller: Any, dither: np.ndarray, bounds: tuple[Any, Any]) -> None:
        self.controller, self.dither, self.bounds = controller, dither, bounds
        self.dt = getattr(controller, "dt", None)
        self.k = 0

    @property
    def last_flags(self) -> Any:
        return getattr(self.controller, "last_flags", None)

    def reset(self, batch: int) -> None:
        if callable(getattr(self.controller, "reset", None)):
            self.controller.reset(batch)
        self.k = 0

    def __call__(self, x: Tensor) -> Tensor:
        u = torch.as_tensor(self.controller(x), dtype=torch.float64)
        d = torch.as_tensor(self.dither[:, min(self.k, self.dither.shape[1] - 1)])
        self.k += 1
        lo, hi = (torch.as_tensor(np.asarray(b, dtype=np.float64)) for b in self.bounds)
        return torch.minimum(torch.maximum(u + d, lo), hi)


def dithered_closed_loop_data(
    system: Any,
    controller: Any,
    x0: Tensor | np.ndarray,
    duration: float,
    dither_rms: float,
    seed: int,
    substeps: int = 10,
    band: tuple[float, float] = DITHER_BAND_HZ,
) -> Any:
    """Closed-loop logs for "identification for control": the plant under ``controller``
    plus a dither, as a :class:`~flinn.data.Dataset` to fine-tune the model on.

    Data from the paper's open-loop excitation rarely visits the equilibria a controller
    holds, and there the drift is small and the input effect is what matters. Running the
    current controller with a dither puts samples exactly where the loop lives and excites
    the input there. The dither (:func:`flinn.dither.dither_schedule`) per loop is a sum of
    8 sines, with frequencies uniform in ``band`` (Hz), random phases and total rms
    ``dither_rms`` (input units). ``controller`` plus dither is clipped to the controller's
    ``u_bounds`` (default: unbounded). Loops that blow up are dropped. For ``m >= 2`` inputs
    each input gets its own dither (drawn after the single-input one from the same
    generator), of rms ``dither_rms`` (a number, or ``m`` numbers, one per input).

    Args:
        system: the plant: a built-in system or any :class:`~flinn.plants.Plant` (on
            hardware, run the exported controller and the dither of ``flinn export
            --dither-rms`` and log the same signals instead).
        controller: e.g. ``model.controller(poles=..., x_eq=...)``; its ``dt`` is the period.
        x0: initial states ``(N, n)``.
        duration: seconds per loop; seed: the dither's seed.

    Returns:
        A dense Dataset ``x (N', K+1, n)``, ``u (N', K+1)`` (``(N', K+1, m)``; the last input
        repeats the one before it; it is never applied), ``dt = controller.dt``; its system
        is the plant's known model's name (None for a plant without one). A plant with
        ``periodic`` angles has its runs cut where they wrap (then a ragged Dataset).
    """
    dt = float(controller.dt)
    plant = as_plant(system, dt, substeps)
    steps = sampling_periods(duration, dt)
    x0 = np.asarray(torch.as_tensor(x0, dtype=torch.float64))
    try:
        dither = dither_schedule(
            seed, x0.shape[0], np.arange(steps + 1) * dt, dither_rms, plant.m, band
        )
    except ArgumentError as exc:
        raise ControlError(f"dither_rms: {exc}") from None
    if plant.m == 1:
        dither = dither[:, :, 0]
    bounds = tuple(getattr(controller, "u_bounds", (-math.inf, math.inf)))
    run = simulate_closed_loop(
        plant,
        _Dithered(controller, dither, bounds),
        x0,
        duration,
        substeps=substeps,
        on_blowup="mark",
    )
    keep = ~run.diverged
    u = run.u[keep].copy()
    u[:, -1] = u[:, -2]
    x: Any = run.x[keep]
    if plant.periodic:  # an angle that wraps: cut the runs there (ragged)
        pieces = [p for xu in zip(x, u, strict=True) for p in split_at_wraps(*xu, plant.periodic)]
        x, u = [p[0] for p in pieces], [p[1] for p in pieces]
    generator = {
        "kind": "closed-loop with dither",
        "controller": repr(controller),
        "dither_rms": np.asarray(dither_rms, dtype=float).tolist(),
        "dither_band_hz": list(band),
        "seed": int(seed),
        "substeps": int(substeps),
    }
    return plant_logs(plant, x, u, dt, generator)


def plant_logs(plant: Any, x: Any, u: Any, dt: float, generator: dict[str, Any]) -> Any:
    """Runs logged on ``plant`` as a :class:`~flinn.data.Dataset` (``x``, ``u`` as the
    Dataset takes them), with ``generator`` as its metadata: the dataset names the plant's
    known model, and a plant without one is named in ``generator["plant"]``."""
    from ..data import Dataset

    known = plant.system
    if known is None:
        generator = {**generator, "plant": plant.name}
    name = (getattr(known, "name", None) or None) if known is not None else None
    return Dataset(x, u, dt, name, plant.state_names, metadata={"generator": generator})
