"""Training configuration: one frozen dataclass, read from and written to TOML."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import FlinnError
from ..losses import EPS2, LossWeights
from ..models import ModelConfig
from .toml_format import dumps, load_toml

__all__ = ["STRATEGIES", "TrainConfig", "load_config", "save_config"]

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
        loss: the weights a1..a4.
        model: the architecture.
    """

    epochs: int = 300
    steps_per_epoch: int = 50
    batch_size: int = 256
    window: int = 100
    curriculum: tuple[int, ...] = (10, 25, 50)
    curriculum_epochs: int = 10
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
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        positive_ints = ("epochs", "steps_per_epoch", "batch_size", "window", "curriculum_epochs")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise FlinnError(f"config {name} must be a positive integer, got {value!r}")
        object.__setattr__(self, "curriculum", tuple(int(w) for w in self.curriculum))
        if any(w < 1 for w in self.curriculum):
            raise FlinnError(f"config curriculum windows must be >= 1, got {self.curriculum}")
        for name in ("learning_rate", "min_learning_rate", "grad_clip", "eps2"):
            if not _positive(getattr(self, name)):
                raise FlinnError(f"config {name} must be a positive number")
        if not 0 < self.plateau_factor < 1:
            raise FlinnError("config plateau_factor must be in (0, 1)")
        if not 0 < self.validation_fraction < 1:
            raise FlinnError("config validation_fraction must be in (0, 1)")
        if not 0 < self.stage1_fraction < 1:
            raise FlinnError("config stage1_fraction must be in (0, 1)")
        for name in ("validation_horizon", "max_minutes", "eps3"):
            value = getattr(self, name)
            if value is not None and not _positive(value):
                raise FlinnError(f"config {name} must be a positive number or unset")
        if self.strategy not in STRATEGIES:
            raise FlinnError(f"config strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        if self.strategy == "two-stage" and self.model.input_form != "gamma-beta":
            # Remark 3 learns gamma = -alpha / beta first, then holds it: the model must
            # represent gamma directly.
            object.__setattr__(
                self, "model", dataclasses.replace(self.model, input_form="gamma-beta")
            )
        if self.state_weights is not None:
            object.__setattr__(self, "state_weights", tuple(float(w) for w in self.state_weights))

    def window_for_epoch(self, epoch: int) -> int:
        """Window length m used in ``epoch`` (0-based) under the curriculum."""
        stages = [w for w in self.curriculum if w < self.window]
        stage = epoch // self.curriculum_epochs
        return stages[stage] if stage < len(stages) else self.window

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (tuples as lists), the TOML file's content."""
        return _plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Build from a (possibly partial) nested dict; unknown keys are an error."""
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise FlinnError(f"unknown config key(s): {', '.join(unknown)}")
        try:
            if "loss" in data:
                data["loss"] = LossWeights(**data["loss"])
            if "model" in data:
                data["model"] = ModelConfig.from_dict(data["model"])
            return cls(**data)
        except TypeError as exc:
            raise FlinnError(f"bad config: {exc}") from None

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def _positive(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < 1e300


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
        comments={"loss": "L = a1 L1 + a2 L2 + a3 L3 + a4 L4", "model": "architecture"},
    )
    atomic_write_text(path, text)


def load_config(path: str | Path) -> TrainConfig:
    """Read a TOML file written by :func:`save_config` (any subset of keys)."""
    path = Path(path)
    if not path.is_file():
        raise FlinnError(f"config file {path} does not exist")
    try:
        data = load_toml(path)
    except Exception as exc:  # tomllib.TOMLDecodeError and friends
        raise FlinnError(f"config file {path} is not valid TOML: {exc}") from None
    return TrainConfig.from_dict(data)
