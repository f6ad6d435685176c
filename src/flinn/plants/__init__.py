"""Plants: what the identification round and the closed-loop runs act on.

One batched protocol (:class:`Plant`: ``reset(x0) -> x``, ``step(u) -> x`` at the model's
``dt``, a state box and an input range) and one adapter per kind of plant: flinn's own
simulators (:class:`SystemPlant`), gymnasium environments (:class:`GymnasiumLoop`, with a
state map), a user's Python file (:func:`load_plant_file`), and ``--plant SPEC`` for all of
them (:func:`plant_from_spec`). Hardware goes through files instead: ``flinn export`` writes
the controller and its dither schedule, the logs come back as a CSV (README, "Your plant").
"""

from .base import LoopPlant, Plant, require_period
from .batch import LoopBatch
from .checked import CheckedPlant
from .gymnasium import PENDULUM, GymnasiumLoop, MujocoStateMap, StateMap, gymnasium_plant
from .python_file import load_plant_file
from .rollout import open_loop_data
from .spec import as_plant, plant_from_spec, require_dimensions
from .system import SystemPlant
from .wraps import split_at_wraps

__all__ = [
    "PENDULUM",
    "CheckedPlant",
    "GymnasiumLoop",
    "LoopBatch",
    "LoopPlant",
    "MujocoStateMap",
    "Plant",
    "StateMap",
    "SystemPlant",
    "as_plant",
    "gymnasium_plant",
    "load_plant_file",
    "open_loop_data",
    "plant_from_spec",
    "require_dimensions",
    "require_period",
    "split_at_wraps",
]
