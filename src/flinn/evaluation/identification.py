"""Identification for control: closed-loop logs of a learned controller plus dither.

A model trained on open-loop excitation rarely sees the equilibria its controller holds.
One round runs the model's own controller on the plant, at several equilibria, with a
multi-sine dither, and returns the logs; ``flinn train --init RUN --data logs.npz``
fine-tunes the model on them together with its own data (docs/closed_loop_notes.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..data import Dataset
from ..errors import ControlError
from ..feedback import LinearizingController, default_outputs
from ..memory_budget import require_fits, trajectory_bytes
from ..models import FLNet
from ..plants import as_plant
from ..systems.registry import is_multi_input
from .closed_loop import dithered_closed_loop_data, plant_logs
from .control_targets import default_poles
from .plant_targets import plant_equilibrium, range_centre, start_box

__all__ = ["identification_data"]


def identification_data(
    model: FLNet,
    system: Any,
    targets: Sequence[float],
    *,
    runs: int = 40,
    duration: float = 2.0,
    dither_rms: float = 1.0,
    poles: Sequence[float] | None = None,
    seed: int = 0,
    start_fraction: float = 0.25,
) -> Dataset:
    """Closed-loop logs of ``model``'s controller on ``system``, regulating ``x1`` to each
    of ``targets`` in turn (``runs`` loops shared among them, ``duration`` seconds each).

    ``system``: a built-in system, or any :class:`~flinn.plants.Plant` that steps at
    ``model.dt`` (a gymnasium environment, a user's plant). Each loop starts within
    ``start_fraction`` of the plant's box (default a quarter) around its equilibrium,
    clipped to the box (:func:`~flinn.evaluation.plant_targets.start_box`: the plant's
    ``state_box``, the model's training box where that is infinite). The equilibrium is the
    known model's, or for a black box the learned model's steady state with that output
    (:func:`~flinn.evaluation.plant_targets.plant_equilibrium`). The controller has
    integral action and saturates to the model's training input range, and the dither
    (8 sines, 0.2-5 Hz, rms ``dither_rms`` in input units) is added before the clip.
    ``poles``: continuous-time, 1/s (default: the benchmark's for the system).
    Loops that blow up are dropped.

    A plant with ``m >= 2`` inputs: each target is the value of the first output (a built-in
    system's ``output_states[0]``, else the controller's first output), with the other
    outputs at 0, or at the middle of a range that does not hold 0
    (:func:`~flinn.evaluation.plant_targets.range_centre`); the controller integrates every
    output, each input gets its own dither of rms ``dither_rms``, and the logs hold ``u`` of
    shape ``(K+1, m)`` per run.
    """
    _check_request(targets, runs, start_fraction)
    plant = as_plant(system, model.dt)
    require_fits(
        trajectory_bytes(runs, duration, model.dt, 2 * int(plant.n) + 2 * int(plant.m) + 1),
        f"{runs} runs of {duration:g} s at dt = {model.dt:g} s",
        "ask for fewer --runs or a shorter --duration",
    )
    chosen = list(poles) if poles is not None else default_poles(plant.system or plant)
    low, high = start_box(plant, model)
    outputs = _outputs(model, plant)
    rng = np.random.default_rng(seed)
    xs: list[np.ndarray] = []
    us: list[np.ndarray] = []
    for i, (target, count) in enumerate(zip(targets, _shares(runs, len(targets)), strict=True)):
        values = [float(target)] + [range_centre(low[o], high[o]) for o in outputs[1:]]
        x_eq = plant_equilibrium(plant, values, outputs, model)
        controller = LinearizingController(
            model, poles_per_second=chosen, x_eq=x_eq, outputs=outputs
        )
        offsets = rng.uniform(start_fraction * low, start_fraction * high, (count, plant.n))
        x0 = np.clip(x_eq + offsets, low, high)
        part = dithered_closed_loop_data(
            plant, controller, x0, duration, dither_rms, seed=seed * 1000 + i
        )
        xs.extend(t.x for t in part)
        us.extend(t.u for t in part)
    if not xs:
        raise ControlError("every closed-loop run blew up: there are no logs to learn from")
    generator = {
        "kind": "closed-loop with dither (identification for control)",
        "targets_x1": [float(t) for t in targets],
        "poles_continuous": [float(p) for p in chosen],
        "dither_rms": float(dither_rms),
        "start_fraction": float(start_fraction),
        "seed": int(seed),
    }
    return plant_logs(plant, xs, us, model.dt, generator)


def _check_request(targets: Sequence[float], runs: int, start_fraction: float) -> None:
    """ControlError unless there are finite targets, at least one run each, and a start
    fraction in (0, 1]."""
    if not targets:
        raise ControlError("give at least one target value of x1")
    try:
        finite = bool(np.isfinite(np.asarray(targets, dtype=np.float64)).all())
    except (TypeError, ValueError):
        finite = False
    if not finite:
        raise ControlError(f"targets must be finite numbers, got {list(targets)}")
    if not (isinstance(start_fraction, (int, float)) and 0.0 < start_fraction <= 1.0):
        raise ControlError(f"start_fraction must be in (0, 1], got {start_fraction!r}")
    if runs < len(targets):
        raise ControlError(f"runs ({runs}) must be at least the number of targets ({len(targets)})")


def _outputs(model: FLNet, plant: Any) -> tuple[int, ...]:
    """The integrated outputs: a built-in multi-input system's ``output_states``, else the
    model's controller's own (:func:`~flinn.feedback.default_outputs`)."""
    known = plant.system
    if plant.m > 1 and known is not None and is_multi_input(known):
        return tuple(known.output_states)
    return default_outputs(model)


def _shares(total: int, count: int) -> list[int]:
    """``total`` split into ``count`` near-equal positive parts."""
    base, extra = divmod(total, count)
    return [base + (1 if i < extra else 0) for i in range(count)]
