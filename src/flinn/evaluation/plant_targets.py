"""Where loops start and what they regulate to on a plant, with or without a known model.

A plant with a known model (a built-in system, :class:`~flinn.plants.SystemPlant`) has its
box and its exact equilibria (:mod:`flinn.evaluation.control_targets`). A black box (a
gymnasium environment, a user's plant) has only what it declares and what the model learned:

* the start box is the plant's ``state_box`` where finite, else the model's training box;
* the equilibrium with output ``x[out] = value`` is ``value`` there and 0 in every other
  state: the rest state of a mechanical plant whose states are positions and velocities.
  Where that is not an equilibrium of the plant, the controller's integrator still takes the
  output to ``value`` and the other states settle where the plant holds it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import ControlError
from ..feedback import TrustRegion
from ..systems.registry import is_multi_input
from .control_targets import equilibrium_at, equilibrium_at_outputs

__all__ = ["plant_equilibrium", "start_box"]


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


def plant_equilibrium(plant: Any, values: Sequence[float], outputs: Sequence[int]) -> np.ndarray:
    """The state ``(n,)`` to regulate to with ``x[outputs] = values`` (see the module
    docstring): the known model's equilibrium, else ``values`` at ``outputs`` and 0 elsewhere."""
    known = getattr(plant, "system", None)
    if known is not None:
        if is_multi_input(known):
            return equilibrium_at_outputs(known, list(values))[0]
        return equilibrium_at(known, float(values[0]), output=int(outputs[0]))[0]
    x_eq = np.zeros(plant.n)
    x_eq[list(outputs)] = np.asarray(values, dtype=np.float64)
    return x_eq
