"""Name -> system registry, so the command line can say ``--system c1``."""

from __future__ import annotations

from collections.abc import Callable

from ..errors import ArgumentError
from .base import ControlAffineSystem
from .multi_input import MixedChains, TwoLinkArm
from .paper import C1, C2, C3

__all__ = [
    "SYSTEMS",
    "get_system",
    "is_multi_input",
    "register_system",
    "system_names",
]

#: Registered system factories; each is called with parameter overrides as keywords.
SYSTEMS: dict[str, Callable[..., ControlAffineSystem]] = {
    "c1": C1,
    "c2": C2,
    "c3": C3,
    "arm": TwoLinkArm,
    "mixed": MixedChains,
}


def register_system(name: str, factory: Callable[..., ControlAffineSystem]) -> None:
    """Make ``factory`` available as ``get_system(name)`` (and to the CLI)."""
    key = name.lower()
    if key in SYSTEMS:
        raise ArgumentError(f"a system named {name!r} is already registered")
    SYSTEMS[key] = factory


def system_names() -> list[str]:
    """Registered names, sorted."""
    return sorted(SYSTEMS)


def get_system(name: str, **params: float) -> ControlAffineSystem:
    """The registered system ``name``, with any parameters overridden by keyword.

    A system's own ``name`` (what a dataset records, ``"two-link-arm"`` for ``"arm"``) is
    accepted as well as its registered name.
    """
    key = _registered_key(name.lower())
    if key not in SYSTEMS:
        raise KeyError(f"unknown system {name!r}; known systems: {', '.join(system_names())}")
    try:
        return SYSTEMS[key](**params)
    except TypeError as exc:
        raise ArgumentError(f"bad parameters for system {name!r}: {exc}") from None


def is_multi_input(system: object) -> bool:
    """True for a system with several inputs: ``system.m > 1``."""
    return getattr(system, "m", 1) > 1


def _registered_key(key: str) -> str:
    if key in SYSTEMS:
        return key
    for registered, factory in SYSTEMS.items():
        # Classes carry their system's name as a class attribute; other factories may not.
        if getattr(factory, "name", None) == key:
            return registered
    return key
