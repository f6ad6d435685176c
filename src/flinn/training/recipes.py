"""Named training recipes: the default configuration for each of the paper's systems."""

from __future__ import annotations

from ..errors import ArgumentError
from .config import TrainConfig

__all__ = ["RECIPES", "default_config"]

#: Per-system defaults; anything not named here is TrainConfig's default.
RECIPES: dict[str, dict] = {
    "c1": {},
    "c2": {},
    "c3": {},
}


def default_config(system: str | None) -> TrainConfig:
    """The recipe for a registered system name, or the generic default."""
    if system is not None and not isinstance(system, str):
        raise ArgumentError(f"system must be a name or None, got {type(system).__name__}")
    return TrainConfig.from_dict(RECIPES.get((system or "").lower(), {}))
