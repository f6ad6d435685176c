"""How a training run ended: the result, the summary it leaves, and whether it learned."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import TrainingDiverged
from ..models import FLNet
from .problem import Problem
from .run_folder import RunFolder
from .state import TrainState

__all__ = ["TrainingResult", "check_learned", "failure_summary", "run_summary", "what_is_kept"]


@dataclass(frozen=True)
class TrainingResult:
    """The outcome of :func:`~flinn.training.train`.

    Attributes:
        model: the best model (lowest validation error), in eval mode.
        run_dir: the run folder, or None when training ran without one.
        history: one dict per epoch (the rows of ``metrics.jsonl``).
        best_epoch: 0-based epoch of the best model; -1: the start (a run from a given
            model that no epoch beat, or one that ran no epoch).
        best_validation_error: its validation error (mean |x_hat - x| / std_x).
        initial_validation_error: the validation error before the first step.
        stopped: why training ended: "epochs", "early-stop", "time-budget", "interrupted".
        seconds: training wall time, summed over resumed sessions.
    """

    model: FLNet
    run_dir: Path | None
    history: list[dict[str, Any]]
    best_epoch: int
    best_validation_error: float
    initial_validation_error: float
    stopped: str
    seconds: float


def check_learned(
    state: TrainState, initial_val: float, stopped: str, say: Callable[[str], None]
) -> None:
    """Fail loudly (TrainingDiverged) when the NaN guard had to undo steps and the best model
    is no better than the untrained one; only warn when a run simply did not improve. A run
    that kept its start (best epoch -1 after some epochs) says so."""
    if stopped == "interrupted" or not math.isfinite(initial_val):
        return
    if state.best_epoch < 0:
        if state.history:
            say(
                f"note: no epoch validated below the starting model ({initial_val:.4g}), so "
                "the best checkpoint is the start"
            )
        return
    if state.best_val < initial_val:
        return
    if state.undone_steps:
        raise TrainingDiverged(
            f"nothing was learned: {state.undone_steps} non-finite steps were undone and the "
            f"best validation error {state.best_val:.4g} is no better than the initial "
            f"model's {initial_val:.4g} (try a smaller learning_rate)"
        )
    say(
        f"warning: the validation error never fell below the initial model's "
        f"({initial_val:.4g}): train longer, or check the data and the learning_rate"
    )


def run_summary(
    state: TrainState, problem: Problem, initial_val: float, stopped: str
) -> dict[str, Any]:
    """summary.json of a run that ended normally (``state.model`` holds the best weights)."""
    eigenvalues = np.linalg.eigvals(state.model.state_space().A)
    return {
        "stopped": stopped,
        **_progress(state, initial_val),
        "eps3": problem.eps3,
        "trajectories": {"train": len(problem.train_set), "validation": len(problem.val_set)},
        "system": problem.dataset.system,
        "state_names": list(problem.dataset.state_names),
        "dt": problem.dataset.dt,
        "device": str(problem.device),
        "threads": torch.get_num_threads(),
        "eigenvalues_A": [[float(e.real), float(e.imag)] for e in eigenvalues],
    }


def failure_summary(
    state: TrainState | None, initial_val: float, exc: BaseException
) -> dict[str, Any]:
    """summary.json after a run failed: how ("diverged", "interrupted", "failed"), why (the
    error's first line) and how far it got."""
    if isinstance(exc, TrainingDiverged):
        stopped = "diverged"
    elif isinstance(exc, KeyboardInterrupt):
        stopped = "interrupted"
    else:
        stopped = "failed"
    lines = str(exc).strip().splitlines()
    reason = lines[0] if lines else type(exc).__name__
    return {"stopped": stopped, "error": reason, **_progress(state, initial_val)}


def what_is_kept(state: TrainState, folder: RunFolder | None) -> str:
    """The end of a divergence message: which checkpoints survive, truthfully."""
    if folder is None:
        return "no run folder was written"
    if state.epoch == 0 and folder.best.is_file():  # only a kept start is saved before epoch 0
        return f"no epoch was saved; best.safetensors still holds the given start ({folder.best})"
    if state.epoch == 0:
        return "no checkpoint was saved (nothing was learned)"
    return f"the last good checkpoints are kept (epoch {state.epoch - 1})"


def _progress(state: TrainState | None, initial_val: float) -> dict[str, Any]:
    if state is None:
        return {"initial_validation_error": initial_val}
    return {
        "epochs_run": len(state.history),
        "best_epoch": state.best_epoch,
        "best_validation_error": state.best_val,
        "initial_validation_error": initial_val,
        "seconds": state.seconds,
    }
