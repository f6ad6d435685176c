"""What ``flinn tune`` searches: parameter ranges over dotted :class:`TrainConfig` fields."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

from ...errors import ConfigError
from ..config import TrainConfig

__all__ = [
    "SEARCH_SPACE",
    "Categorical",
    "Float",
    "Int",
    "Parameter",
    "Widths",
    "apply_params",
    "check_space",
    "space_to_dict",
    "suggest_config",
    "unsearched_fields",
]


@dataclass(frozen=True)
class _Range:
    """A number in ``[low, high]``, uniform or (``log``) log-uniform; ``kind`` names it in
    :meth:`to_dict`."""

    kind: ClassVar[str]
    low: float
    high: float
    log: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.kind, "low": self.low, "high": self.high, "log": self.log}


@dataclass(frozen=True)
class Float(_Range):
    """A float in ``[low, high]``, uniform or (``log``) log-uniform."""

    kind: ClassVar[str] = "float"

    def suggest(self, trial: Any, name: str) -> float:
        return trial.suggest_float(name, self.low, self.high, log=self.log)


@dataclass(frozen=True)
class Int(_Range):
    """An integer in ``[low, high]`` (both included)."""

    kind: ClassVar[str] = "int"
    low: int
    high: int

    def suggest(self, trial: Any, name: str) -> int:
        return trial.suggest_int(name, self.low, self.high, log=self.log)


@dataclass(frozen=True)
class Categorical:
    """One of ``choices`` (numbers, strings or booleans)."""

    choices: tuple[Any, ...]

    def suggest(self, trial: Any, name: str) -> Any:
        return trial.suggest_categorical(name, list(self.choices))

    def to_dict(self) -> dict[str, Any]:
        return {"type": "categorical", "choices": list(self.choices)}


@dataclass(frozen=True)
class Widths:
    """Hidden-layer widths, one of ``choices``; Optuna sees them as labels like ``"64x64"``
    (its categorical choices must be scalars)."""

    choices: tuple[tuple[int, ...], ...]

    def suggest(self, trial: Any, name: str) -> tuple[int, ...]:
        label = trial.suggest_categorical(name, [_label(w) for w in self.choices])
        return tuple(int(w) for w in label.split("x"))

    def to_dict(self) -> dict[str, Any]:
        return {"type": "widths", "choices": [list(w) for w in self.choices]}


Parameter = Float | Int | Categorical | Widths

#: What ``flinn tune`` searches: dotted TrainConfig fields (``model.*``, ``loss.*`` are the
#: tables) and their ranges. Everything else comes from the base configuration.
SEARCH_SPACE: Mapping[str, Parameter] = MappingProxyType(
    {
        "learning_rate": Float(1e-4, 1e-2, log=True),
        "batch_size": Categorical((64, 128, 256, 512)),
        "window": Categorical((25, 50, 100, 200)),
        "curriculum_epochs": Int(2, 20),
        "model.blocks": Int(1, 3),
        "model.coupling_hidden": Widths(((32, 32), (64, 64), (128, 128), (64, 64, 64))),
        "model.alpha_hidden": Widths(((32, 32), (64, 64), (128, 128))),
        "model.beta_hidden": Widths(((32, 32), (64, 64), (128, 128))),
        "loss.a5": Categorical((0.0, 0.01, 0.1, 1.0)),
    }
)


def space_to_dict(space: Mapping[str, Parameter]) -> dict[str, dict[str, Any]]:
    """The search space as plain JSON-ready data (what provenance.json records)."""
    return {name: spec.to_dict() for name, spec in space.items()}


def check_space(base: TrainConfig, space: Mapping[str, Parameter]) -> None:
    """Raise ConfigError unless every key of ``space`` is a field of ``base``."""
    fields = base.to_dict()
    for key in space:
        _field(fields, key)


def apply_params(base: TrainConfig, values: Mapping[str, Any]) -> TrainConfig:
    """``base`` with the dotted fields in ``values`` changed (validated like a new config)."""
    data = base.to_dict()
    for key, value in values.items():
        table, name = _field(data, key)
        table[name] = list(value) if isinstance(value, tuple) else value
    return TrainConfig.from_dict(data)


def suggest_config(
    trial: Any, base: TrainConfig, space: Mapping[str, Parameter] = SEARCH_SPACE
) -> TrainConfig:
    """A trial's configuration: ``base`` with every field of ``space`` drawn by ``trial``
    (an ``optuna.trial.Trial``, or a ``FixedTrial`` to rebuild one)."""
    return apply_params(base, {name: spec.suggest(trial, name) for name, spec in space.items()})


def unsearched_fields(base: TrainConfig, space: Mapping[str, Parameter]) -> dict[str, Any]:
    """The base configuration's fields that ``space`` leaves alone, dotted (``model.blocks``)
    and JSON-ready: what every trial of a study shares, so what makes their scores comparable."""
    flat: dict[str, Any] = {}
    for key, value in base.to_dict().items():
        if isinstance(value, dict):
            flat.update({f"{key}.{name}": inner for name, inner in value.items()})
        else:
            flat[key] = value
    return {key: value for key, value in flat.items() if key not in space}


def _field(data: dict[str, Any], key: str) -> tuple[dict[str, Any], str]:
    """The table of a config dict that holds the dotted ``key``, and the field's name."""
    head, _, name = key.rpartition(".")
    table = data.get(head) if head else data
    if not isinstance(table, dict) or name not in table:
        raise ConfigError(f"search space key {key!r} is not a config field")
    return table, name


def _label(widths: tuple[int, ...]) -> str:
    return "x".join(str(w) for w in widths)
