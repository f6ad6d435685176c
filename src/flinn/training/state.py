"""The state of a training run: what each epoch changes and a checkpoint saves.

:class:`TrainState` holds the model, Adam, the plateau scheduler, the window RNG and the
bookkeeping (epoch, stage, best validation error...). Its fields other than the torch
objects are the *committed* values: those the run folder's checkpoints hold. The loop in
:mod:`~flinn.training.trainer` computes an epoch's new state and only adopts it once saved,
so an interrupted run never reports what its files do not hold.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..errors import CheckpointError, DataError, RunFolderError
from ..models import FLNet
from .checkpoint import Checkpoint
from .config import TrainConfig

__all__ = ["Snapshot", "TrainState", "initial_state", "make_optimizer", "resume_state", "stage_of"]

Optimizer = torch.optim.Adam
Scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau


@dataclass
class TrainState:
    """Everything an epoch changes.

    Attributes:
        model, optimizer, scheduler, rng: trained in place by every step.
        stage: "joint", "stage1" or "stage2".
        epoch: the next epoch to run (0-based).
        best_val, best_epoch: the best validation error so far and its epoch (-1: none).
        best_state: the best model's ``state_dict`` (a copy).
        bad_epochs: epochs since the last improvement (early stopping, plateaus).
        seconds: training time over all sessions.
        undone_steps: optimizer steps the NaN guard undid, over all sessions.
        history: the metrics rows of the epochs run so far.
    """

    model: FLNet
    optimizer: Optimizer
    scheduler: Scheduler
    rng: np.random.Generator
    stage: str
    epoch: int = 0
    best_val: float = math.inf
    best_epoch: int = -1
    best_state: dict[str, Any] = field(default_factory=dict)
    bad_epochs: int = 0
    seconds: float = 0.0
    undone_steps: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)

    def replace(self, **changes: Any) -> TrainState:
        """A shallow copy with some fields changed (the torch objects are shared)."""
        return dataclasses.replace(self, **changes)

    def info(self) -> dict[str, Any]:
        """The training state a checkpoint saves with the weights (plain JSON)."""
        return {
            "epoch": self.epoch - 1,  # the last finished epoch
            "stage": self.stage,
            "best_val": self.best_val if math.isfinite(self.best_val) else None,
            "best_epoch": self.best_epoch,
            "bad_epochs": self.bad_epochs,
            "seconds": self.seconds,
            "undone_steps": self.undone_steps,
            "rng_state": self.rng.bit_generator.state,
            "scheduler": self.scheduler.state_dict(),
        }


def stage_of(config: TrainConfig, epoch: int, seconds: float = 0.0) -> str:
    """The strategy's stage for an epoch: stage 1 takes ``stage1_fraction`` of the epochs
    and, under a time budget, of the budget too (whichever ends first)."""
    if config.strategy == "joint":
        return "joint"
    if epoch >= int(round(config.stage1_fraction * config.epochs)):
        return "stage2"
    if (
        config.max_minutes is not None
        and seconds >= config.stage1_fraction * config.max_minutes * 60
    ):
        return "stage2"
    return "stage1"


def trainable(model: FLNet, stage: str) -> list[torch.nn.Parameter]:
    """Parameters updated in a stage of the two-stage strategy (all of them when joint)."""
    if stage == "stage1":  # gamma, phi, A, B on zero-input data; beta plays no part
        return [p for name, p in model.named_parameters() if not name.startswith("beta_net.")]
    if stage == "stage2":  # gamma fixed
        return [p for name, p in model.named_parameters() if not name.startswith("alpha_net.")]
    return list(model.parameters())


def make_optimizer(
    model: FLNet, stage: str, lr: float, config: TrainConfig
) -> tuple[Optimizer, Scheduler]:
    """Adam on the stage's parameters and its plateau scheduler."""
    optimizer = torch.optim.Adam(trainable(model, stage), lr=lr)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer,
        factor=config.plateau_factor,
        patience=config.plateau_patience,
        min_lr=config.min_learning_rate,
    )
    return optimizer, scheduler


def initial_state(model: FLNet, config: TrainConfig) -> TrainState:
    """The state before the first step of a new run."""
    stage = stage_of(config, 0)
    optimizer, scheduler = make_optimizer(model, stage, config.learning_rate, config)
    return TrainState(
        model=model,
        optimizer=optimizer,
        scheduler=scheduler,
        rng=np.random.default_rng(np.random.SeedSequence([config.seed, 1])),
        stage=stage,
        best_state=copy.deepcopy(model.state_dict()),
    )


def resume_state(
    model: FLNet,
    config: TrainConfig,
    last: Checkpoint,
    best: Checkpoint | None,
    fingerprint: str,
) -> TrainState:
    """The state saved in the ``last`` checkpoint, applied to ``model`` (built from
    ``config``); ``best`` gives the best weights. Raises a one-line error when the data,
    the architecture or the saved training state do not fit."""
    info = last.info
    if info.get("data_fingerprint") != fingerprint:
        raise DataError(
            "the data differs from the data this run was trained on: resume with the same dataset"
        )
    _check_architecture(config, last.model.config)
    model.load_state_dict(last.model.state_dict())
    try:
        epoch = int(info["epoch"])
        seconds = float(info["seconds"])
        # Continue in the checkpoint's stage: the loop switches stages exactly as it would have.
        stage = str(info.get("stage", stage_of(config, epoch, seconds)))
        optimizer, scheduler = make_optimizer(model, stage, config.learning_rate, config)
        if last.optimizer_state is not None:
            optimizer.load_state_dict(last.optimizer_state)
            scheduler.load_state_dict(info["scheduler"])
        rng = np.random.default_rng()
        rng.bit_generator.state = info["rng_state"]
        best_val = info["best_val"]
        state = TrainState(
            model=model,
            optimizer=optimizer,
            scheduler=scheduler,
            rng=rng,
            stage=stage,
            epoch=epoch + 1,
            best_val=math.inf if best_val is None else float(best_val),
            best_epoch=int(info["best_epoch"]),
            bad_epochs=int(info["bad_epochs"]),
            seconds=seconds,
            undone_steps=int(info.get("undone_steps", 0)),
        )
    except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as exc:
        raise CheckpointError(
            f"the last checkpoint's training state is incomplete or damaged: {exc!r}"
        ) from None
    if stage not in ("joint", "stage1", "stage2") or epoch < 0:
        raise CheckpointError(f"the last checkpoint has a bad stage or epoch ({stage}, {epoch})")
    state.best_state = copy.deepcopy(_best_source(model, best, state).state_dict())
    return state


def _best_source(model: FLNet, best: Checkpoint | None, state: TrainState) -> FLNet:
    """The best weights: best.safetensors, unless the run stopped after saving an improved
    last checkpoint but before the best one (the last is saved first): then the last."""
    if best is not None and best.info.get("epoch") == state.best_epoch:
        return best.model
    if state.best_epoch == state.epoch - 1:
        return model
    return best.model if best is not None else model


def _check_architecture(config: TrainConfig, saved: Any) -> None:
    """config.toml's [model] must still describe the checkpoint's network."""
    if config.model == saved:
        return
    changed = [
        f"{f.name} = {getattr(config.model, f.name)!r} (checkpoint: {getattr(saved, f.name)!r})"
        for f in dataclasses.fields(config.model)
        if getattr(config.model, f.name) != getattr(saved, f.name)
    ]
    raise RunFolderError(
        "config.toml's [model] no longer matches the checkpoint's architecture: "
        + "; ".join(changed)
        + ". Restore it to resume, or start a new run with --config"
    )


class Snapshot:
    """A copy of the weights and Adam's state after the last good step, to roll back to.

    Taking one copies into tensors allocated once (cheap next to a step); restoring puts
    the copy back and then sets the learning rate, so halvings on repeated failures compound.
    """

    def __init__(self, optimizer: Optimizer) -> None:
        self._optimizer = optimizer
        self._params = [p for group in optimizer.param_groups for p in group["params"]]
        self._weights = [p.detach().clone() for p in self._params]
        # Adam's per-parameter state (None where it has none yet: Adam creates it lazily).
        self._adam: list[dict[str, Any] | None] = [None] * len(self._params)
        self.take()

    def take(self) -> None:
        """Record the current state (after a good step)."""
        states = self._optimizer.state
        with torch.no_grad():
            for i, p in enumerate(self._params):
                self._weights[i].copy_(p)
                current, saved = states.get(p), self._adam[i]
                if current is None:
                    self._adam[i] = None
                elif saved is None or saved.keys() != current.keys():
                    self._adam[i] = {k: _copy(v) for k, v in current.items()}
                else:
                    for key, value in current.items():
                        if isinstance(value, torch.Tensor) and saved[key].shape == value.shape:
                            saved[key].copy_(value)
                        else:
                            saved[key] = _copy(value)

    def restore(self, lr_factor: float = 1.0) -> None:
        """Put the recorded state back, then scale the current learning rates by ``lr_factor``
        (the current ones, not the recorded ones: repeated halvings compound)."""
        states = self._optimizer.state
        lrs = [group["lr"] * lr_factor for group in self._optimizer.param_groups]
        with torch.no_grad():
            for p, weights, saved in zip(self._params, self._weights, self._adam, strict=True):
                p.copy_(weights)
                p.grad = None
                if saved is None:
                    states.pop(p, None)
                else:
                    states[p] = {k: _copy(v) for k, v in saved.items()}
        for group, lr in zip(self._optimizer.param_groups, lrs, strict=True):
            group["lr"] = lr


def _copy(value: Any) -> Any:
    return value.detach().clone() if isinstance(value, torch.Tensor) else copy.deepcopy(value)
