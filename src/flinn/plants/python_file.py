"""A user's plant from a Python file: ``--plant path/to/file.py:NAME``.

``NAME`` is a class or a factory (callable without arguments) that returns the plant:

* an object with ``batched = True`` is a batched :class:`~flinn.plants.base.Plant`
  (``reset(x0 (N, n))``, ``step(u (N, m))``), used as it is;
* anything else is one loop (:class:`~flinn.plants.base.LoopPlant`, ``reset(x0 (n,))``,
  ``step(u (m,))``), and flinn calls ``NAME()`` once per loop it runs
  (:class:`~flinn.plants.batch.LoopBatch`).

Either has ``dt`` (s), ``state_box`` and ``input_range`` (``(low, high)`` pairs), and may
have ``state_names`` and ``name``. The file is imported as a module of its own (its
folder is not put on ``sys.path``). A file that does not import, a missing ``NAME`` or an
object without the protocol is refused in one line; an exception raised later by the
plant's own ``reset`` or ``step`` is the plant's and keeps its traceback.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

from ..errors import PlantError
from .batch import LoopBatch

__all__ = ["load_file_object", "load_plant_file"]

_PROTOCOL = ("reset", "step", "dt", "state_box", "input_range")


def load_file_object(path: str | Path, name: str, flag: str = "--plant") -> Any:
    """The object ``name`` of the Python file ``path``, imported as a module of its own.

    ``flag`` starts every message (``--plant``, ``--prior``).

    Raises:
        PlantError: no such file, not ``.py``, an import that fails, no ``name`` in it.
    """
    where = Path(path)
    label = f"{flag} {where}:{name}"
    if where.suffix != ".py":
        raise PlantError(f"{label}: the file must be a .py file")
    if not where.is_file():
        raise PlantError(f"{label}: no such file {str(where)!r}")
    if not name.isidentifier():
        raise PlantError(f"{label}: {name!r} is not a Python name")
    module = _import(where, label)
    if not hasattr(module, name):
        public = sorted(k for k in vars(module) if not k.startswith("_"))[:12]
        raise PlantError(f"{label}: {where.name} defines no {name!r} (it has {public})")
    return getattr(module, name)


def load_plant_file(path: str | Path, name: str) -> Any:
    """The plant ``name`` of the Python file ``path``, batched (see the module docstring).

    Raises:
        PlantError: no such file, not ``.py``, an import that fails, no ``name`` in it, a
            ``name`` that is not callable or returns an object without the protocol.
    """
    label = f"{Path(path)}:{name}"
    factory = load_file_object(path, name)
    if not callable(factory):
        raise PlantError(
            f"--plant {label}: {name} is a {type(factory).__name__}, not a class or a factory "
            "(flinn calls it to make each plant)"
        )
    first = _made(factory, label)
    if getattr(first, "batched", False) is True:
        return first
    made = [first]

    def make() -> Any:
        return made.pop() if made else _made(factory, label)

    return LoopBatch(make, name=str(getattr(first, "name", "") or label))


def _import(where: Path, label: str) -> Any:
    """Import ``where`` as a fresh module; its failure as one line."""
    module_name = f"flinn_user_plant_{abs(hash(str(where.resolve())))}"
    spec = importlib.util.spec_from_file_location(module_name, where)
    if spec is None or spec.loader is None:
        raise PlantError(f"{label}: cannot import {str(where)!r}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module  # dataclasses and pickling look the module up there
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # the user's file: any error it raises is theirs to fix
        sys.modules.pop(module_name, None)
        raise PlantError(f"{label}: importing it raised {_one_line(exc)}") from None
    return module


def _made(factory: Any, label: str) -> Any:
    """``factory()``, checked to have the plant protocol; failures as one line."""
    try:
        plant = factory()
    except Exception as exc:  # the user's constructor
        raise PlantError(f"--plant {label}: calling it raised {_one_line(exc)}") from None
    missing = [attr for attr in _PROTOCOL if not hasattr(plant, attr)]
    if missing:
        raise PlantError(
            f"--plant {label}: the {type(plant).__name__} it returns has no {', '.join(missing)} "
            "(a plant needs reset, step, dt, state_box, input_range)"
        )
    return plant


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
