"""The system or plant a command runs on: ``--system NAME`` or ``--plant SPEC``."""

from __future__ import annotations

import argparse

from ..errors import FlinnError

__all__ = ["load_plant", "load_system", "require_matching_system"]


def load_system(name: str | None, dataset_system: str | None = None):  # noqa: ANN201
    """The system named (or the dataset's), single- or multi-input."""
    from ..systems import get_system

    chosen = name or dataset_system
    if not chosen:
        raise FlinnError("the dataset names no system: give --system")
    try:
        system = get_system(chosen)
    except KeyError as exc:
        raise FlinnError(exc.args[0]) from None
    return system


def load_plant(args: argparse.Namespace, model):  # noqa: ANN001, ANN201
    """The built-in ``--system`` or the ``--plant SPEC`` to run ``model`` on, refusing one
    with another number of inputs or states (one line)."""
    from ..plants import plant_from_spec, require_dimensions

    if args.plant is None:
        system = load_system(args.system)
        require_matching_system(model, system)
        return system
    plant = plant_from_spec(args.plant, dt=float(model.dt), seed=getattr(args, "seed", 0) or 0)
    require_dimensions(plant, int(model.n), int(getattr(model, "m", 1)))
    return plant


def require_matching_system(model, system) -> int:  # noqa: ANN001
    """The number of inputs, refusing a model and a system that differ in it or in the
    number of states (one line)."""
    inputs = int(getattr(system, "m", 1))
    label = getattr(system, "name", "") or type(system).__name__
    if int(getattr(model, "m", 1)) != inputs:
        raise FlinnError(f"the model has {getattr(model, 'm', 1)} inputs but {label} has {inputs}")
    if int(model.n) != int(system.n):
        raise FlinnError(f"the model has {model.n} states but {label} has {system.n}")
    return inputs
