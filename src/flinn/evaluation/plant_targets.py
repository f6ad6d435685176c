"""Where loops start and what they regulate to on a plant, with or without a known model.

A plant with a known model (a built-in system, :class:`~flinn.plants.SystemPlant`) has its
box and its exact equilibria (:mod:`flinn.evaluation.control_targets`). A black box (a
gymnasium environment, a user's plant) has only what it declares and what the model learned:

* the start box is the plant's ``state_box`` where finite, else the model's training box;
* the equilibrium with output ``x[out] = value`` is the learned model's steady state there
  (:func:`model_equilibrium`): ``phi(x) = A phi(x) + B v`` for some ``v``, found from
  ``value`` in the output and each other state at the :func:`range_centre` of its range in
  the start box (0 where that range holds 0). On a mechanical plant, whose states are
  positions and velocities, that is its rest state; on a process (two tanks, whose levels
  are never 0), it is the levels the model holds still.
  Without a model, or where the model has no steady state there in the box, it is that
  start point: the controller's integrator still takes the output to ``value``, and the
  other states settle where the plant holds it.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from ..errors import ControlError
from ..feedback import TrustRegion, default_outputs
from ..feedback.learned_maps import controlling_model
from ..systems.registry import is_multi_input
from .control_targets import equilibrium_at, equilibrium_at_outputs, gauss_newton

__all__ = [
    "mid_range_target",
    "model_equilibrium",
    "plant_equilibrium",
    "range_centre",
    "start_box",
    "steady_state_note",
]


def start_box(plant: Any, model: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` ``(n,)``: ``plant.state_box``, with each infinite bound replaced by the
    model's training box (:class:`~flinn.feedback.TrustRegion`); refused where both are
    unknown."""
    low, high = (np.array(b, dtype=np.float64) for b in plant.state_box)
    if np.isfinite(low).all() and np.isfinite(high).all():
        return low, high
    region = TrustRegion.of_model(model) if model is not None else None
    if region is not None and region.known:
        low = np.where(np.isfinite(low), low, region.x_min)
        high = np.where(np.isfinite(high), high, region.x_max)
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        unknown = [plant.state_names[i] for i in np.flatnonzero(~np.isfinite(high - low))]
        raise ControlError(
            f"plant {plant.name!r} has no bounds for {unknown} and the model stores no "
            "training box: give the plant a finite state_box"
        )
    return low, high


def range_centre(low: float, high: float) -> float:
    """Where a state's set-points centre in its range ``[low, high]``: 0 where the range
    holds 0 (a position, an angle), else its middle (a level, a temperature)."""
    return 0.0 if low <= 0.0 <= high else (float(low) + float(high)) / 2


def mid_range_target(model: Any, plant: Any) -> np.ndarray:
    """A black box's default set-point ``(n,)`` where its box leaves out the origin: the
    learned model's steady state (:func:`model_equilibrium`) with each output the model's
    controller integrates at the :func:`range_centre` of its range in the start box.
    ControlError where that state is not found inside the box (ask for ``--x-eq``)."""
    outputs = default_outputs(model)
    low, high = start_box(plant, model)
    values = [range_centre(low[o], high[o]) for o in outputs]
    steady = _steady_state_in_box(model, values, outputs, low, high)[1]
    if steady is None:
        pairs = zip(outputs, values, strict=True)
        named = ", ".join(f"{plant.state_names[o]} = {v:.4g}" for o, v in pairs)
        raise ControlError(
            f"the origin lies outside {plant.name}'s box, and the learned model holds no "
            f"state inside it with {named}: give the state to regulate to, --x-eq"
        )
    return steady


def plant_equilibrium(
    plant: Any, values: Sequence[float], outputs: Sequence[int], model: Any = None
) -> np.ndarray:
    """The state ``(n,)`` to regulate to with ``x[outputs] = values`` (see the module
    docstring): the known model's equilibrium, else the learned ``model``'s steady state
    where it lies in the start box, else ``values`` at ``outputs`` and elsewhere the
    :func:`range_centre` of each state's range in the start box (0 without a model)."""
    known = getattr(plant, "system", None)
    if known is not None:
        if is_multi_input(known):
            return equilibrium_at_outputs(known, list(values))[0]
        return equilibrium_at(known, float(values[0]), output=int(outputs[0]))[0]
    x_eq = np.zeros(plant.n)
    x_eq[list(outputs)] = np.asarray(values, dtype=np.float64)
    if model is None:
        return x_eq
    guess, steady = _steady_state_in_box(model, values, outputs, *start_box(plant, model))
    return guess if steady is None else steady


def _steady_state_in_box(
    model: Any, values: Sequence[float], outputs: Sequence[int], low: np.ndarray, high: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None]:
    """The search's start ``(n,)`` (``values`` at ``outputs``, every other state at the
    :func:`range_centre` of its range in ``[low, high]``) and ``model``'s steady state from
    there (:func:`model_equilibrium`), None where none is found inside ``[low, high]``."""
    guess = np.array([range_centre(lo, hi) for lo, hi in zip(low, high, strict=True)])
    guess[list(outputs)] = np.asarray(values, dtype=np.float64)
    steady = model_equilibrium(model, values, outputs, guess)
    inside = steady is not None and bool(np.all((low <= steady) & (steady <= high)))
    return guess, steady if inside else None


def model_equilibrium(
    model: Any, values: Sequence[float], outputs: Sequence[int], guess: np.ndarray
) -> np.ndarray | None:
    """The learned model's steady state ``x (n,)`` with ``x[outputs] = values``: ``x`` and
    ``v (m,)`` with ``phi(x) = A phi(x) + B v`` for the model the controllers run on
    (:func:`~flinn.feedback.learned_maps.controlling_model`), by damped Gauss-Newton in
    float64 from ``guess (n,)`` and ``v = 0``; None where it does not converge."""
    twin = copy.deepcopy(controlling_model(model)).double().eval()
    n, m = int(twin.n), int(twin.m)
    a = twin.A.detach() - torch.eye(n, dtype=torch.float64)
    b = twin.B.detach().reshape(n, m)
    outs = list(outputs)
    target = torch.as_tensor(np.asarray(values, dtype=np.float64).reshape(-1))
    scale = 1.0 + float(target.abs().max())

    def equations(p: torch.Tensor) -> torch.Tensor:
        z = twin.phi(p[:n][None])[0]
        return torch.cat([a @ z + b @ p[n:], p[outs] - target])

    start = np.concatenate([np.asarray(guess, dtype=np.float64), np.zeros(m)])
    p, res = gauss_newton(equations, start, scale)
    if not (np.isfinite(p).all() and np.abs(res).max() <= 1e-9 * scale):
        return None
    return p[:n]


def steady_state_note(
    model: Any, x_eq: np.ndarray, outputs: Sequence[int], width: np.ndarray, names: Any
) -> list[str]:
    """A note where ``x_eq`` ``(n,)`` is no steady state of ``model``: the state it holds with
    the same ``outputs``, where a loop's other states settle instead (more than 1 % of the
    box ``width`` ``(n,)`` away in some state); none where it is, or none is found.
    ``names``: the state names, or anything with ``state_names``."""
    outs = list(outputs)
    x_eq = np.asarray(x_eq, dtype=np.float64)
    steady = model_equilibrium(model, x_eq[outs], outs, x_eq)
    if steady is None or not np.any(np.abs(steady - x_eq) > 0.01 * np.asarray(width)):
        return []
    names = list(getattr(names, "state_names", names))
    given = ", ".join(f"{names[i]} = {x_eq[i]:.4g}" for i in outs)
    held = " ".join(f"{v:.4g}" for v in steady)
    return [
        f"the learned model's steady state with {given} is x = ({held}), not --x-eq: "
        "where --x-eq is not the plant's own steady state either, a loop's other states "
        "settle elsewhere"
    ]
