"""Identification for control: closed-loop logs of a learned controller plus dither.

A model trained on open-loop excitation rarely sees the equilibria its controller holds.
One round runs the model's own controller on the plant, at several equilibria, with a
multi-sine dither, and returns the logs; ``flinn train --init RUN --data logs.npz``
fine-tunes the model on them together with its own data (docs/closed_loop_notes.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..data import Dataset
from ..errors import ControlError
from ..feedback import poles_from_continuous
from ..memory_budget import require_fits, trajectory_bytes
from ..models import FLNet
from ..systems.base import ControlAffineSystem
from ..systems.multi_input import MultiInputSystem
from ..systems.registry import is_multi_input
from .closed_loop import dithered_closed_loop_data
from .control_targets import default_poles, equilibrium_at, equilibrium_at_outputs

__all__ = ["identification_data"]


def identification_data(
    model: FLNet,
    system: ControlAffineSystem | MultiInputSystem,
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

    Each loop starts within ``start_fraction`` of the system's initial box (default a quarter)
    around its equilibrium, clipped to the box;
    the controller has integral action and saturates to the model's training input range,
    and the dither (8 sines, 0.2-5 Hz, rms ``dither_rms`` in input units) is added before
    the clip. ``poles``: continuous-time, 1/s (default: the benchmark's for the system).
    Loops that blow up are dropped.

    A system with ``m >= 2`` inputs: each target is the value of the first output,
    ``x[system.output_states[0]]``, with the other outputs at 0 (the equilibrium of
    :func:`~flinn.evaluation.control_targets.equilibrium_at_outputs`); the controller
    integrates ``system.output_states``, each input gets its own dither of rms
    ``dither_rms``, and the logs hold ``u`` of shape ``(K+1, m)`` per run.
    """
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
    m = system.m if is_multi_input(system) else 1
    require_fits(
        trajectory_bytes(runs, duration, model.dt, 2 * system.n + 2 * m + 1),
        f"{runs} runs of {duration:g} s at dt = {model.dt:g} s",
        "ask for fewer --runs or a shorter --duration",
    )
    name = getattr(system, "name", "")
    chosen = list(poles) if poles is not None else default_poles(system)
    discrete = poles_from_continuous(chosen, model.dt)
    low, high = (np.asarray(b, dtype=np.float64) for b in system.initial_box)
    rng = np.random.default_rng(seed)
    xs: list[np.ndarray] = []
    us: list[np.ndarray] = []
    for i, (target, count) in enumerate(zip(targets, _shares(runs, len(targets)), strict=True)):
        if is_multi_input(system):
            values = [float(target)] + [0.0] * (system.m - 1)
            x_eq, _ = equilibrium_at_outputs(system, values)
            controller = model.controller(
                poles=discrete, x_eq=x_eq, outputs=tuple(system.output_states)
            )
        else:
            x_eq, _ = equilibrium_at(system, float(target))
            controller = model.controller(poles=discrete, x_eq=x_eq)
        offsets = rng.uniform(start_fraction * low, start_fraction * high, (count, system.n))
        x0 = np.clip(x_eq + offsets, low, high)
        part = dithered_closed_loop_data(
            system, controller, x0, duration, dither_rms, seed=seed * 1000 + i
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
    return Dataset(
        xs, us, model.dt, name or None, system.state_names, metadata={"generator": generator}
    )


def _shares(total: int, count: int) -> list[int]:
    """``total`` split into ``count`` near-equal positive parts."""
    base, extra = divmod(total, count)
    return [base + (1 if i < extra else 0) for i in range(count)]
