"""Training (Algorithm 1 with Adam): one explicit loop of short named steps.

:func:`train` prepares the problem (:mod:`~flinn.training.problem`), opens the run folder,
starts or resumes the state (:mod:`~flinn.training.state`), then for every epoch enters its
stage, trains, validates and saves; at the end it writes the summary and returns the best
model. A step whose loss, gradient or weights are not finite is undone: the weights and
Adam go back to the last good step and the learning rate halves (again on every failure).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from ..data import Dataset
from ..errors import RunFolderError, TrainingDiverged
from ..losses import LossWeights, flinn_loss
from ..models import FLNet
from .checkpoint import load_checkpoint, save_checkpoint
from .config import TrainConfig, load_config, save_config
from .outcome import TrainingResult, check_learned, failure_summary, run_summary, what_is_kept
from .problem import Problem, dataset_fingerprint, prepare, validation_error
from .run_folder import RunFolder
from .state import Snapshot, TrainState, initial_state, make_optimizer, resume_state, stage_of

__all__ = ["TrainingResult", "dataset_fingerprint", "train"]

#: Consecutive non-finite steps (each undone, with the learning rate halved) after which
#: training gives up; an epoch without a single finite step also ends it.
MAX_BAD_STEPS = 5

Say = Callable[[str], None]


def train(
    dataset: Dataset,
    config: TrainConfig | None = None,
    run_dir: str | Path | None = None,
    *,
    resume: bool = False,
    zero_input: Dataset | None = None,
    default_state_weights: tuple[float, ...] | None = None,
    device: str = "auto",
    progress: bool = True,
    log: Say | None = None,
    init: FLNet | None = None,
) -> TrainingResult:
    """Learn a feedback linearization of the system behind ``dataset``.

    Args:
        dataset: training trajectories (dense or ragged); a share is held out for validation.
        config: the training configuration (default :class:`TrainConfig`). Ignored when
            resuming: the run folder's ``config.toml`` is used.
        run_dir: run folder for config, metrics, checkpoints and summary (None: none written,
            no resume possible). A new run needs a new or empty folder; the folder is locked
            while training (a second writer gets :class:`~flinn.errors.RunLockedError`).
        resume: continue from ``run_dir``'s last checkpoint; with the same data the loss
            curve continues exactly as if never interrupted.
        zero_input: zero-input trajectories for stage 1 of the two-stage strategy.
        default_state_weights: L1 weights when the config sets none (e.g. the system's).
        device: "auto" (CUDA when present), "cpu" or "cuda".
        progress: show a progress bar with loss and ETA on stderr.
        log: where to send one-line messages (default: stderr).
        init: start from this trained model instead of new weights (fine-tuning on added
            data): its architecture, normalisers and weights are kept, and its training
            domain grows to cover ``dataset``. Give the same ``init`` again to resume.

    Raises:
        TrainingDiverged: the loss stayed non-finite, or the NaN guard had to step in and
            nothing was learned (the summary says so; the last good checkpoints are kept).

    Ctrl-C stops after saving nothing partial: ``last.safetensors`` holds the last finished
    epoch, so ``resume`` continues from there.
    """
    say = log or (lambda msg: print(msg, file=sys.stderr))
    folder = RunFolder(Path(run_dir)) if run_dir is not None else None
    if resume:
        if folder is None or not folder.last.is_file():
            raise RunFolderError(f"cannot resume: {run_dir} holds no last.safetensors checkpoint")
        with folder.hold(new=False):
            config = load_config(folder.config)
            problem, model = prepare(
                dataset, config, zero_input, default_state_weights, device, init
            )
            return _run(problem, model, folder, resume=True, progress=progress, say=say)
    config = config or TrainConfig()
    if init is not None:
        config = config.replace(model=init.config)
    # Everything about the data is checked before the run folder is created.
    problem, model = prepare(dataset, config, zero_input, default_state_weights, device, init)
    if folder is None:
        return _run(problem, model, None, resume=False, progress=progress, say=say)
    with folder.hold(new=True):
        return _run(problem, model, folder, resume=False, progress=progress, say=say)


def _run(
    problem: Problem,
    model: FLNet,
    folder: RunFolder | None,
    *,
    resume: bool,
    progress: bool,
    say: Say,
) -> TrainingResult:
    """Start or resume, train, finish; a failure leaves a summary that says what happened."""
    state: TrainState | None = None
    initial_val = math.nan
    try:
        if resume:
            state, initial_val = _resume(problem, model, folder, say)
        else:
            state, initial_val = _start(problem, model, folder)
        state, stopped = _train(state, problem, folder, progress, say)
        check_learned(state, initial_val, stopped, say)
        return _finish(state, problem, folder, initial_val, stopped)
    except BaseException as exc:
        if folder is not None:
            folder.write_summary_best_effort(failure_summary(state, initial_val, exc))
        raise


def _start(problem: Problem, model: FLNet, folder: RunFolder | None) -> tuple[TrainState, float]:
    """A new run: the initial state and validation error; the folder's first files."""
    state = initial_state(model, problem.config)
    initial_val = validation_error(model, problem.x_val, problem.u_val)
    if folder is not None:
        folder.write(folder.config, lambda path: save_config(problem.config, path))
        folder.start_metrics()
        folder.write_summary({"stopped": "running", "initial_validation_error": initial_val})
    return state, initial_val


def _resume(
    problem: Problem, model: FLNet, folder: RunFolder, say: Say
) -> tuple[TrainState, float]:
    """The state of the last checkpoint; the metrics log made to match it."""
    last = load_checkpoint(folder.last, device=problem.device, expect_n=problem.dataset.n)
    best = load_checkpoint(folder.best, device=problem.device) if folder.best.is_file() else None
    state = resume_state(model, problem.config, last, best, problem.fingerprint)
    row = last.info.get("row")
    for note in folder.repair_metrics(state.epoch, row if isinstance(row, dict) else None):
        say(f"warning: {note}")
    state.history = folder.read_metrics()
    initial = folder.read_summary().get("initial_validation_error")
    say(f"resuming {folder.root} at epoch {state.epoch}")
    return state, math.nan if initial is None else float(initial)


def _train(
    state: TrainState, problem: Problem, folder: RunFolder | None, progress: bool, say: Say
) -> tuple[TrainState, str]:
    """Epochs until the budget, early stopping or Ctrl-C; returns the last saved state."""
    config = problem.config
    with _progress_bar(config.epochs, state.epoch, progress) as bar:
        try:
            while state.epoch < config.epochs:
                state = _enter_stage(state, problem)
                new, row, improved = _run_epoch(state, problem, say)
                # Ctrl-C waits until the epoch's files are written and its state adopted; a
                # failed save keeps the old state, so the summary only reports what is on disk.
                with _sigint_deferred():
                    if folder is not None:
                        _save_epoch(folder, problem, new, row, improved)
                    state = new
                    state.history.append(row)
                if bar is not None:
                    bar.set_postfix(
                        loss=f"{row['total']:.3g}",
                        val=f"{row['val_error']:.3g}",
                        best=f"{state.best_val:.3g}",
                        m=row["window"],
                    )
                    bar.update(1)
                stopped = _stop_reason(state, config)
                if stopped:
                    return state, stopped
        except KeyboardInterrupt:
            say(
                "interrupted: the last finished epoch is saved"
                + (f"; continue with: flinn train --resume {folder.root}" if folder else "")
            )
            return state, "interrupted"
        except TrainingDiverged as exc:
            raise TrainingDiverged(f"{exc}; {what_is_kept(state, folder)}") from None
    return state, "epochs"


def _enter_stage(state: TrainState, problem: Problem) -> TrainState:
    """The state for the next epoch's stage: stage 2 starts from the best stage-1 model
    with a fresh optimizer."""
    config = problem.config
    stage = "stage2" if state.stage == "stage2" else stage_of(config, state.epoch, state.seconds)
    if stage == state.stage:
        return state
    state.model.load_state_dict(state.best_state)
    optimizer, scheduler = make_optimizer(state.model, stage, config.learning_rate, config)
    return state.replace(
        stage=stage, optimizer=optimizer, scheduler=scheduler, best_val=math.inf, bad_epochs=0
    )


def _run_epoch(
    state: TrainState, problem: Problem, say: Say
) -> tuple[TrainState, dict[str, Any], bool]:
    """Train and validate one epoch: the state after it (not yet saved), its metrics row
    and whether it improved on the best validation error."""
    config, epoch = problem.config, state.epoch
    start = time.perf_counter()
    window = min(config.window_for_epoch(epoch), problem.sampler.max_window())
    terms, undone = _train_epoch(state, problem, window, say)
    val = validation_error(state.model, problem.x_val, problem.u_val)
    if not math.isfinite(val):
        raise TrainingDiverged(
            f"training diverged: the validation error is not finite at epoch {epoch} (try a "
            "smaller learning_rate or window)"
        )
    state.scheduler.step(val)
    improved = val < state.best_val
    new = state.replace(
        epoch=epoch + 1,
        best_val=val if improved else state.best_val,
        best_epoch=epoch if improved else state.best_epoch,
        best_state=copy.deepcopy(state.model.state_dict()) if improved else state.best_state,
        bad_epochs=0 if improved else state.bad_epochs + 1,
        seconds=state.seconds + time.perf_counter() - start,
        undone_steps=state.undone_steps + undone,
    )
    row = {
        "epoch": epoch,
        "stage": state.stage,
        "window": window,
        "lr": state.optimizer.param_groups[0]["lr"],
        **{k: terms[k] for k in ("total", "l1", "l2", "l3", "l4", "l5")},
        "controllability": terms["controllability"],
        "max_abs_v": terms["max_abs_v"],
        "val_error": val,
        "best_val_error": new.best_val,
        "seconds": new.seconds,
    }
    return new, row, improved


def _train_epoch(
    state: TrainState, problem: Problem, window: int, say: Say
) -> tuple[dict[str, float], int]:
    """``steps_per_epoch`` Adam steps: the mean of each loss term over the good steps, and
    how many steps were undone."""
    config, model, optimizer = problem.config, state.model, state.optimizer
    model.train()
    source = problem.zero_sampler if state.stage == "stage1" else problem.sampler
    window = min(window, source.max_window())
    loss_weights: LossWeights = config.loss
    if state.stage == "stage1":
        # With u = 0, v = gamma(x) and beta plays no part; L4 waits for stage 2.
        loss_weights = dataclasses.replace(loss_weights, a4=0.0)
    params = [p for group in optimizer.param_groups for p in group["params"]]
    last_good = Snapshot(optimizer)
    sums: dict[str, float] = {}
    done = undone = streak = 0
    for _ in range(config.steps_per_epoch):
        x, u = source.sample(config.batch_size, window, state.rng)
        terms = _step(model, optimizer, params, x, u, problem, loss_weights)
        if terms is None:
            undone, streak = undone + 1, streak + 1
            last_good.restore(lr_factor=0.5)
            say(
                f"non-finite loss or weights at window m={window}: restored the last good "
                f"state and halved the learning rate to {optimizer.param_groups[0]['lr']:.2g}"
            )
            if streak >= MAX_BAD_STEPS:
                raise TrainingDiverged(
                    f"training diverged: {streak} non-finite steps in a row at window "
                    f"m={window} (try a smaller learning_rate or window)"
                )
            continue
        last_good.take()
        done, streak = done + 1, 0
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + v
    if not done:
        raise TrainingDiverged(
            f"training diverged: no finite step in a whole epoch at window m={window} "
            "(try a smaller learning_rate or window)"
        )
    return {k: v / done for k, v in sums.items()}, undone


def _step(
    model: FLNet,
    optimizer: torch.optim.Optimizer,
    params: list[torch.nn.Parameter],
    x: torch.Tensor,
    u: torch.Tensor,
    problem: Problem,
    loss_weights: LossWeights,
) -> dict[str, float] | None:
    """One Adam step on a batch: the loss terms, or None when the loss, the gradient or the
    new weights are not finite (the weights may then be spoiled: restore them)."""
    config = problem.config
    terms = flinn_loss(
        model,
        x,
        u,
        eps3=problem.eps3,
        weights=loss_weights,
        state_weights=problem.weights,
        eps2=config.eps2,
        step_scale=problem.step_scale,
        step_weights=problem.step_weights,
    )
    optimizer.zero_grad(set_to_none=True)
    if not bool(torch.isfinite(terms.total)):
        return None
    terms.total.backward()
    norm = torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
    if not bool(torch.isfinite(norm)):
        return None
    optimizer.step()
    if not all(bool(torch.isfinite(p).all()) for p in params):
        return None
    return terms.as_floats()


def _save_epoch(
    folder: RunFolder, problem: Problem, state: TrainState, row: dict[str, Any], improved: bool
) -> None:
    """Log the row, then save the last and (if better) the best checkpoint.

    The row goes first: if the process dies before the checkpoint, resuming drops it and
    runs that epoch again; the last checkpoint also carries it, to repair a log that lost
    it. The last checkpoint goes before the best: resuming takes the best weights from the
    last one when the best checkpoint is older than the best epoch it records.
    """
    info = {
        "state_names": list(problem.dataset.state_names),
        "system": problem.dataset.system,
        "eps3": problem.eps3,
        "data_fingerprint": problem.fingerprint,
        **state.info(),
        "row": row,
    }
    folder.append_metrics(row)
    with folder.writing(folder.last):
        save_checkpoint(folder.last, state.model, {**info, "kind": "last"}, state.optimizer)
    if improved:
        with folder.writing(folder.best):
            save_checkpoint(folder.best, state.model, {**info, "kind": "best"})


def _stop_reason(state: TrainState, config: TrainConfig) -> str | None:
    if state.bad_epochs >= config.early_stop_patience and state.stage != "stage1":
        return "early-stop"
    # The budget counts training time over all sessions, so a resumed run stops where the
    # uninterrupted one would have.
    if config.max_minutes is not None and state.seconds / 60.0 >= config.max_minutes:
        return "time-budget"
    return None


def _finish(
    state: TrainState,
    problem: Problem,
    folder: RunFolder | None,
    initial_val: float,
    stopped: str,
) -> TrainingResult:
    """The best model, in eval mode, and the run's summary."""
    state.model.load_state_dict(state.best_state)
    state.model.eval()
    if folder is not None:
        folder.write_summary(run_summary(state, problem, initial_val, stopped))
    return TrainingResult(
        model=state.model,
        run_dir=folder.root if folder else None,
        history=state.history,
        best_epoch=state.best_epoch,
        best_validation_error=state.best_val,
        initial_validation_error=initial_val,
        stopped=stopped,
        seconds=state.seconds,
    )


@contextmanager
def _progress_bar(total: int, initial: int, show: bool) -> Iterator[Any]:
    if not show:
        yield None
        return
    from tqdm import tqdm

    with tqdm(
        total=total,
        initial=initial,
        desc="training",
        unit="epoch",
        file=sys.stderr,
        dynamic_ncols=True,
    ) as bar:
        yield bar


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C back until the block is done (so an epoch's files are all written or
    none is); the interrupt then happens as usual."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[tuple[int, Any]] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append((signum, frame)))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)
        if caught:
            if callable(previous):
                previous(*caught[0])
            elif previous == signal.SIG_DFL:
                signal.raise_signal(signal.SIGINT)
