"""Training configuration: one frozen dataclass, read from and written to TOML."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..losses import EPS2, LossWeights
from ..models import ModelConfig
from .toml_format import dumps, load_toml

__all__ = [
    "STRATEGIES",
    "TrainConfig",
    "changed_keys",
    "load_config",
    "overlay_config",
    "save_config",
]

#: Training strategies: the paper's joint training, and Remark 3's two-stage training.
STRATEGIES = ("joint", "two-stage")


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run (with the data and the seed, it is reproducible).

    Attributes:
        epochs: maximum number of epochs.
        steps_per_epoch: optimizer steps per epoch (one batch of windows each).
        batch_size: windows per batch.
        window: window length m (steps) after the curriculum.
        curriculum: shorter window lengths used first, each for ``curriculum_epochs``.
        curriculum_epochs: epochs per curriculum stage.
        early_windows: share of each batch's windows that begin within one window length of
            a trajectory's start, where the transient from its initial state is; uniform
            starts rarely draw it (0: every start equally likely, the paper's sampling).
        learning_rate: Adam's initial learning rate (the paper's 1e-3).
        plateau_factor, plateau_patience, min_learning_rate: ReduceLROnPlateau on the
            validation error.
        early_stop_patience: stop after this many epochs without a better validation error.
        validation_fraction: share of trajectories held out for validation.
        validation_horizon: seconds of each validation trajectory predicted open loop
            (None: the whole trajectory).
        max_minutes: training-time budget in minutes (summed over resumed sessions); training
            stops cleanly after the epoch that spends it.
        seed: seeds the split, the initial weights and the window sampling.
        strategy: "joint" or "two-stage" (Remark 3; sets ``model.input_form`` to
            "gamma-beta").
        stage1_fraction: share of the epochs (and of ``max_minutes``, if set) spent on stage 1
            of the two-stage strategy.
        grad_clip: maximum gradient norm.
        state_weights: per-state L1 weights (None: the system's paper weights, else 1).
        normalize_loss: divide L1's per-state errors by the training variance of each state.
        eps2: L2 floor as a fraction of the initial controllability.
        eps3: L3 bound on |v| (None: 1.1 x the largest normalized training input).
        loss: the weights a1..a5 (a5, flinn's one-step term, defaults to 0: the paper's
            loss; config files written before it existed read the same).
        outputs: the states a multi-input controller integrates, one per input, as state
            names or indices (``["q1", "q2"]``); None: the ``[model]`` table's, else a
            built-in system's, else inferred from the data
            (:func:`flinn.training.outputs.infer_outputs`). Training records the states
            chosen in ``model.outputs``.
        model: the architecture.
    """

    epochs: int = 300
    steps_per_epoch: int = 50
    batch_size: int = 256
    window: int = 100
    curriculum: tuple[int, ...] = (10, 25, 50)
    curriculum_epochs: int = 10
    early_windows: float = 0.0
    learning_rate: float = 1e-3
    plateau_factor: float = 0.5
    plateau_patience: int = 15
    min_learning_rate: float = 1e-5
    early_stop_patience: int = 60
    validation_fraction: float = 0.2
    validation_horizon: float | None = None
    max_minutes: float | None = None
    seed: int = 0
    strategy: str = "joint"
    stage1_fraction: float = 0.4
    grad_clip: float = 10.0
    state_weights: tuple[float, ...] | None = None
    normalize_loss: bool = True
    eps2: float = EPS2
    eps3: float | None = None
    loss: LossWeights = field(default_factory=LossWeights)
    outputs: tuple[str | int, ...] | None = None
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        # Types are checked, not coerced: a TOML "true" or 2.5 where an integer belongs is a
        # typo to report, and bool is an int subclass in Python, so it is excluded by hand.
        for name in _POSITIVE_INTS:
            value = getattr(self, name)
            if not (_is_int(value) and 1 <= value <= _MAX_INT):
                raise ConfigError(f"config {name} must be a positive integer, got {_show(value)}")
        if not (_is_int(self.seed) and 0 <= self.seed <= _MAX_INT):
            raise ConfigError(
                f"config seed must be an integer in [0, 2**63), got {_show(self.seed)}"
            )
        if not (
            isinstance(self.curriculum, (list, tuple))
            and all(_is_int(w) and 1 <= w <= _MAX_INT for w in self.curriculum)
        ):
            raise ConfigError(
                "config curriculum must be a list of positive integer window lengths, "
                f"got {_show(self.curriculum)}"
            )
        object.__setattr__(self, "curriculum", tuple(self.curriculum))
        for name in ("learning_rate", "min_learning_rate", "grad_clip", "eps2"):
            value = getattr(self, name)
            if not _positive(value):
                raise ConfigError(f"config {name} must be a positive number, got {_show(value)}")
        for name in ("plateau_factor", "validation_fraction", "stage1_fraction"):
            value = getattr(self, name)
            if not (_is_number(value) and 0 < value < 1):
                raise ConfigError(f"config {name} must be a number in (0, 1), got {_show(value)}")
        if not (_is_number(self.early_windows) and 0 <= self.early_windows <= 1):
            raise ConfigError(
                f"config early_windows must be a number in [0, 1], got {_show(self.early_windows)}"
            )
        for name in ("validation_horizon", "max_minutes", "eps3"):
            value = getattr(self, name)
            if value is not None and not _positive(value):
                raise ConfigError(
                    f"config {name} must be a positive number or unset, got {_show(value)}"
                )
        if not isinstance(self.strategy, str) or self.strategy not in STRATEGIES:
            raise ConfigError(
                f"config strategy must be one of {STRATEGIES}, got {_show(self.strategy)}"
            )
        if not isinstance(self.normalize_loss, bool):
            raise ConfigError(
                f"config normalize_loss must be true or false, got {_show(self.normalize_loss)}"
            )
        if self.state_weights is not None:
            object.__setattr__(self, "state_weights", _state_weights(self.state_weights))
        if self.outputs is not None:
            object.__setattr__(self, "outputs", _outputs(self.outputs))
        if isinstance(self.loss, Mapping):
            object.__setattr__(self, "loss", _loss_weights(self.loss))
        elif not isinstance(self.loss, LossWeights):
            raise ConfigError(f"config loss must be a table of a1..a4, got {_show(self.loss)}")
        if isinstance(self.model, Mapping):
            object.__setattr__(self, "model", ModelConfig.from_dict(self.model))
        elif not isinstance(self.model, ModelConfig):
            raise ConfigError(f"config model must be a table of fields, got {_show(self.model)}")
        if self.strategy == "two-stage" and self.model.input_form != "gamma-beta":
            # Remark 3 learns gamma = -alpha / beta first, then holds it: the model must
            # represent gamma directly.
            object.__setattr__(
                self, "model", dataclasses.replace(self.model, input_form="gamma-beta")
            )

    def window_for_epoch(self, epoch: int) -> int:
        """Window length m used in ``epoch`` (0-based) under the curriculum."""
        stages = [w for w in self.curriculum if w < self.window]
        stage = epoch // self.curriculum_epochs
        return stages[stage] if stage < len(stages) else self.window

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (tuples as lists), the TOML file's content (a single-input
        model's table as it always was: see :meth:`ModelConfig.to_dict`)."""
        data = {**dataclasses.asdict(self), "model": self.model.to_dict()}
        for key in ("balance_horizons", "shooting"):  # at their defaults: stored as always
            if not getattr(self.loss, key):
                del data["loss"][key]
        return _plain(data)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Build from a (possibly partial) nested dict; unknown keys are an error."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"a config must be a table of fields, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(_key(k) for k in set(data) - known)
        if unknown:
            raise ConfigError(f"unknown config key(s): {', '.join(unknown)}")
        try:
            return cls(**dict(data))
        except TypeError as exc:  # a safety net: every field is checked above
            raise ConfigError(f"bad config: {_one_line(exc)}") from None

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed (validated like a new config)."""
        try:
            return dataclasses.replace(self, **changes)
        except TypeError as exc:  # an unknown field name
            raise ConfigError(f"bad config change: {_one_line(exc)}") from None


_POSITIVE_INTS = (
    "epochs",
    "steps_per_epoch",
    "batch_size",
    "window",
    "curriculum_epochs",
    "plateau_patience",
    "early_stop_patience",
)
_MAX_INT = 2**63 - 1  # TOML integers are 64-bit: larger ones would not read back


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _positive(value: Any) -> bool:
    return _is_number(value) and 0 < value < 1e300


def _show(value: Any, limit: int = 60) -> str:
    """A short one-line ``repr`` of a user's value for an error message."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _key(key: Any) -> str:
    return key if isinstance(key, str) and key.isidentifier() else _show(key, 40)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _state_weights(weights: Any) -> tuple[float, ...]:
    """Per-state L1 weights: finite, >= 0 (a negative one would maximise that error), not all 0."""
    ok = isinstance(weights, (list, tuple)) and len(weights) > 0
    ok = ok and all(_is_number(w) and 0 <= w < 1e300 for w in weights)
    if not ok or not any(w > 0 for w in weights):
        raise ConfigError(
            "config state_weights must be a list of finite numbers >= 0, not all 0, "
            f"got {_show(weights)}"
        )
    return tuple(float(w) for w in weights)


def _outputs(outputs: Any) -> tuple[str | int, ...]:
    """State names (non-empty strings) or indices (ints >= 0), at least one, none twice."""
    ok = isinstance(outputs, (list, tuple)) and len(outputs) > 0
    ok = ok and all(
        (isinstance(o, str) and 0 < len(o) <= 200) or (_is_int(o) and 0 <= o <= _MAX_INT)
        for o in outputs
    )
    if not ok or len(set(outputs)) != len(outputs):
        raise ConfigError(
            "config outputs must be a list of distinct state names or indices, one per input, "
            f"got {_show(outputs)}"
        )
    return tuple(outputs)


def _loss_weights(table: Mapping[str, Any]) -> LossWeights:
    known = {f.name for f in dataclasses.fields(LossWeights)}
    unknown = sorted(_key(k) for k in set(table) - known)
    if unknown:
        raise ConfigError(f"unknown config key(s): {', '.join('loss.' + k for k in unknown)}")
    return LossWeights(**dict(table))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def save_config(config: TrainConfig, path: str | Path) -> None:
    """Write ``config`` as a commented TOML file that a person can edit and pass back."""
    from ..atomic import atomic_write_text

    text = "# flinn training configuration (edit and pass back with --config)\n" + dumps(
        config.to_dict(),
        comments={
            "loss": "L = a1 L1 + a2 L2 + a3 L3 + a4 L4 + a5 L5 (L5: one-step term)",
            "model": "architecture",
        },
    )
    atomic_write_text(path, text)


def load_config(path: str | Path, base: TrainConfig | None = None) -> TrainConfig:
    """Read a TOML file written by :func:`save_config` (any subset of keys).

    ``base``: the configuration the file's keys overlay (a system's recipe); the
    ``[loss]`` and ``[model]`` tables overlay key by key. None: :class:`TrainConfig`'s
    defaults.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = load_toml(path)
    except Exception as exc:  # tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError...
        raise ConfigError(f"config file {path} is not valid TOML: {_one_line(exc)}") from None
    return TrainConfig.from_dict(data) if base is None else overlay_config(base, data)


def overlay_config(base: TrainConfig, data: Mapping[str, Any]) -> TrainConfig:
    """``base`` with the keys of ``data`` (a partial config table) on top; the ``loss`` and
    ``model`` tables overlay key by key, so ``{"loss": {"a5": 1}}`` keeps the base's a1..a4."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"a config must be a table of fields, got {type(data).__name__}")
    merged = base.to_dict()
    for key, value in data.items():
        if key in ("loss", "model") and isinstance(value, Mapping):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    return TrainConfig.from_dict(merged)


def changed_keys(base: TrainConfig, config: TrainConfig) -> list[str]:
    """The keys (``loss.a5`` for a table's) whose values differ between two configs."""
    old, new = _flat(base.to_dict()), _flat(config.to_dict())
    return [key for key in new if old.get(key) != new[key]] + [k for k in old if k not in new]


def _flat(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, Mapping):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[prefix + key] = value
    return flat
