"""``--plant SPEC`` to a plant, and any plant-like object to the one checked form.

SPEC is one of

* ``gymnasium:ENV_ID``: a gymnasium environment (:mod:`flinn.plants.gymnasium`);
* ``path/to/file.py:NAME``: a user's Python plant (:mod:`flinn.plants.python_file`);
* ``system:NAME`` or a built-in system's name (``c1``): flinn's simulator
  (:class:`~flinn.plants.system.SystemPlant`).
"""

from __future__ import annotations

from typing import Any

from ..errors import PlantError
from ..systems.base import ControlAffineSystem
from ..systems.registry import get_system
from .base import require_period
from .checked import CheckedPlant
from .system import SystemPlant

__all__ = ["as_plant", "plant_from_spec", "require_dimensions", "spec_system"]

_FORMS = "gymnasium:ENV_ID, path/to/file.py:NAME, or a built-in system (system:c1)"


def plant_from_spec(
    spec: str, dt: float | None = None, substeps: int = 10, seed: int = 0
) -> CheckedPlant:
    """The plant that ``spec`` names (see the module docstring), checked.

    Args:
        spec: the ``--plant`` text.
        dt: the model's sampling period, s: a plant that steps at another is refused (a
            built-in system is sampled at it).
        substeps: RK4 steps per period of a built-in system.
        seed: the seed of a gymnasium environment's generator.

    Raises:
        PlantError: a malformed spec, or one whose plant cannot be made (one line).
    """
    text = spec.strip()
    kind, sep, rest = text.partition(":")
    if sep and kind == "gymnasium":
        from .gymnasium import gymnasium_plant

        if not rest:
            raise PlantError(f"--plant {spec!r}: name the environment, e.g. gymnasium:Pendulum-v1")
        return as_plant(gymnasium_plant(rest, dt, seed=seed), dt)
    system = spec_system(spec)
    if system is not None:
        return as_plant(system, dt, substeps)
    path, sep, name = text.rpartition(":")
    if sep and path.endswith(".py"):
        from .python_file import load_plant_file

        return as_plant(load_plant_file(path, name), dt)
    raise PlantError(f"--plant {spec!r}: give {_FORMS}")


def spec_system(spec: str) -> ControlAffineSystem | None:
    """The built-in system that ``spec`` names (``system:NAME`` or a bare ``NAME``), or None
    where it names another kind of plant.

    Raises:
        PlantError: a system name that flinn does not know.
    """
    text = spec.strip()
    kind, sep, rest = text.partition(":")
    if sep and kind == "system":
        name = rest
    elif text and not sep and not text.endswith(".py"):
        name = text
    else:
        return None
    try:
        return get_system(name)
    except KeyError as exc:
        raise PlantError(f"--plant {spec!r}: {exc.args[0]}") from None


def as_plant(obj: Any, dt: float | None = None, substeps: int = 10) -> CheckedPlant:
    """Any plant in the one form the loop runners use: a built-in system becomes a
    :class:`SystemPlant` at period ``dt``; a plant is checked (:class:`CheckedPlant`) and
    refused unless it steps at ``dt`` (when given)."""
    if isinstance(obj, CheckedPlant):
        require_period(obj, dt)
        return obj
    if isinstance(obj, ControlAffineSystem):
        if dt is None:
            raise PlantError("a system as a plant needs the sampling period dt (s)")
        return CheckedPlant(SystemPlant(obj, dt, substeps))
    plant = CheckedPlant(obj)
    require_period(plant, dt)
    return plant


def require_dimensions(plant: CheckedPlant, n: int, m: int) -> None:
    """Refuse (one line) a plant with another number of inputs (first) or states than a
    model's ``n`` states and ``m`` inputs."""
    if plant.m != m:
        raise PlantError(f"the model has {m} inputs but plant {plant.name!r} has {plant.m}")
    if plant.n != n:
        raise PlantError(f"the model has {n} states but plant {plant.name!r} has {plant.n}")
