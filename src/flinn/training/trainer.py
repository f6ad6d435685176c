"""Training (Algorithm 1 with Adam): one explicit loop of short named steps.

:func:`train` prepares the problem (:mod:`~flinn.training.problem`), opens the run folder,
starts or resumes the state (:mod:`~flinn.training.state`), then for every epoch enters its
stage, trains, validates and saves; at the end it writes the summary and returns the best
model. A step whose loss, gradient or weights are not finite is undone: the weights and
Adam go back to the last good step and the learning rate halves (again on every failure).

Under ``torchrun`` the same loop runs on every rank with a share of each batch, gradients
averaged over the ranks and rank 0 writing the run folder (:mod:`~flinn.training.distributed`);
without it none of that code runs.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, ExitStack, contextmanager, nullcontext
from pathlib import Path
from typing import Any, TypeVar

import torch

from ..data import Dataset
from ..errors import ConfigError, RunFolderError, TrainingDiverged
from ..losses import LossWeights, flinn_loss
from ..models import FLNet
from .checkpoint import load_checkpoint, save_checkpoint
from .config import TrainConfig, load_config, save_config
from .distributed import Group, session
from .outcome import TrainingResult, check_learned, failure_summary, run_summary, what_is_kept
from .problem import Problem, dataset_fingerprint, prepare, validation_error
from .run_folder import RunFolder
from .state import Snapshot, TrainState, initial_state, make_optimizer, resume_state, stage_of

__all__ = ["TrainingResult", "dataset_fingerprint", "train"]

#: Consecutive non-finite steps (each undone, with the learning rate halved) after which
#: training gives up; an epoch without a single finite step also ends it.
MAX_BAD_STEPS = 5

Say = Callable[[str], None]
T = TypeVar("T")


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
    on_epoch: Callable[[int, float], None] | None = None,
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
        progress: show a progress bar on stderr: L1 (and L5 where weighted), the
            validation error, the barriers while active, the ETA.
        log: where to send one-line messages (default: stderr).
        init: start from this trained model instead of new weights (fine-tuning on added
            data): its architecture, normalisers and weights are kept, and its training
            domain grows to cover ``dataset``. Give the same ``init`` again to resume.
            A run that starts from a given solution (``init``, or a ``config.model.prior``)
            keeps it: the start is the best model until an epoch validates below it, so
            training never returns a model worse than the one it was given.
        on_epoch: called as ``on_epoch(epoch, validation_error)`` after each epoch is
            saved (0-based epoch; under torchrun on every rank). An exception it raises
            stops training there and propagates (a hyper-parameter search prunes so).

    Raises:
        TrainingDiverged: the loss stayed non-finite, or the NaN guard had to step in and
            nothing was learned (the summary says so; the last good checkpoints are kept).

    Ctrl-C stops after saving nothing partial: ``last.safetensors`` holds the last finished
    epoch, so ``resume`` continues from there.
    """
    say = log or (lambda msg: print(msg, file=sys.stderr))
    keeps_start = init is not None or (config is not None and config.model.prior is not None)
    # Every path below passes these on.
    run = functools.partial(_run, on_epoch=on_epoch, keep_start=keeps_start)
    with session(device) as group, _noting_interrupts(group):
        if group is not None:
            device = str(group.device)
            if not group.is_main:  # rank 0 speaks for all
                say, progress = _silent, False
        folder = RunFolder(Path(run_dir)) if run_dir is not None else None
        if resume:
            if folder is None or not folder.last.is_file():
                raise RunFolderError(
                    f"cannot resume: {run_dir} holds no last.safetensors checkpoint"
                )
            with _hold(folder, group, new=False):
                config = load_config(folder.config)
                problem, model = prepare(
                    dataset, config, zero_input, default_state_weights, device, init, False
                )
                return run(
                    problem, model, folder, resume=True, progress=progress, say=say, group=group
                )
        config = config or TrainConfig()
        if init is not None:
            config = config.replace(model=init.config)
        # Everything about the data is checked before the run folder is created.
        problem, model = prepare(dataset, config, zero_input, default_state_weights, device, init)
        if folder is None:
            return run(problem, model, None, resume=False, progress=progress, say=say, group=group)
        with _hold(folder, group, new=True):
            return run(
                problem, model, folder, resume=False, progress=progress, say=say, group=group
            )


def _run(
    problem: Problem,
    model: FLNet,
    folder: RunFolder | None,
    *,
    resume: bool,
    progress: bool,
    say: Say,
    group: Group | None = None,
    on_epoch: Callable[[int, float], None] | None = None,
    keep_start: bool = False,
) -> TrainingResult:
    """Start or resume, train, finish; a failure leaves a summary that says what happened.
    ``keep_start``: the start is the best model until an epoch beats it (see :func:`train`).

    Under torchrun every rank runs this with the same ``folder``, which rank 0 alone writes.
    """
    state: TrainState | None = None
    initial_val = math.nan
    try:
        if group is not None:
            _check_ranks_share(problem, group)
        if resume:
            state, initial_val = _resume(problem, model, folder, say, group)
        else:
            state, initial_val = _start(problem, model, folder, group, keep_start)
            if keep_start:
                say(start_note(initial_val))
        if group is not None:
            group.agree("model and training state", _state_digest(state))
        state, stopped = _train(state, problem, folder, progress, say, group, on_epoch)
        check_learned(state, initial_val, stopped, say)
        return _finish(state, problem, folder, initial_val, stopped, group)
    except BaseException as exc:
        # A resume refused before it loaded a state leaves the run's files as they were.
        refused = resume and state is None
        if folder is not None and not refused and (group is None or group.is_main):
            folder.write_summary_best_effort(failure_summary(state, initial_val, exc))
        raise


def _start(
    problem: Problem,
    model: FLNet,
    folder: RunFolder | None,
    group: Group | None = None,
    keep_start: bool = False,
) -> tuple[TrainState, float]:
    """A new run: the initial state and validation error; the folder's first files.
    ``keep_start``: the start is the best model so far (best epoch -1), saved as the first
    ``best.safetensors``, so an epoch must validate below it to replace it."""
    state = initial_state(model, problem.config)
    initial_val = _validate(model, problem, group)
    keep = keep_start and math.isfinite(initial_val)
    if keep:
        state = state.replace(best_val=initial_val)
    if folder is not None:

        def first_files() -> None:
            folder.write(folder.config, lambda path: save_config(problem.config, path))
            folder.start_metrics()
            folder.write_summary({"stopped": "running", "initial_validation_error": initial_val})
            if keep:
                info = {**_checkpoint_info(problem, state), "kind": "best"}
                with folder.writing(folder.best):
                    save_checkpoint(folder.best, model, info)

        _on_main(group, first_files)
    return state, initial_val


def start_note(validation: float) -> str:
    """What a run from a given start (a prior, ``init``) says of it before training: its
    validation error, and a warning where it is above 1. The error is a mean |error| in
    standard deviations of the data, so predicting the data's mean scores about 1 or less."""
    note = f"the given start validates at {validation:.4g} before training"
    if not validation <= 1.0:
        note += (
            ": worse than predicting a constant, so it is no help (check the prior or the "
            "model given, or train without it)"
        )
    return note


def _resume(
    problem: Problem, model: FLNet, folder: RunFolder, say: Say, group: Group | None = None
) -> tuple[TrainState, float]:
    """The state of the last checkpoint (every rank loads it); the metrics log made to
    match it (by rank 0, which gives the others its rows)."""
    last = load_checkpoint(folder.last, device=problem.device, expect_n=problem.dataset.n)
    best = load_checkpoint(folder.best, device=problem.device) if folder.best.is_file() else None
    state = resume_state(model, problem.config, last, best, problem.fingerprint)
    row = last.info.get("row")

    def logs() -> tuple[list[dict[str, Any]], Any]:
        for note in folder.repair_metrics(state.epoch, row if isinstance(row, dict) else None):
            say(f"warning: {note}")
        history = folder.read_metrics()
        return history, folder.read_summary().get("initial_validation_error")

    state.history, initial = _on_main(group, logs)
    say(f"resuming {folder.root} at epoch {state.epoch}")
    return state, math.nan if initial is None else float(initial)


def _train(
    state: TrainState,
    problem: Problem,
    folder: RunFolder | None,
    progress: bool,
    say: Say,
    group: Group | None = None,
    on_epoch: Callable[[int, float], None] | None = None,
) -> tuple[TrainState, str]:
    """Epochs until the budget, early stopping or Ctrl-C; returns the last saved state."""
    config = problem.config
    with _progress_bar(config.epochs, state.epoch, progress) as bar:
        try:
            while state.epoch < config.epochs:
                state = _enter_stage(state, problem)
                new, row, improved = _run_epoch(state, problem, say, group)
                # Ctrl-C waits until the epoch's files are written and its state adopted; a
                # failed save keeps the old state, so the summary only reports what is on disk.
                with _sigint_deferred():
                    if folder is not None:
                        save = functools.partial(_save_epoch, folder, problem, new, row, improved)
                        _on_main(group, save)
                    state = new
                    state.history.append(row)
                if bar is not None:
                    bar.set_postfix(_bar_terms(row, problem, state.best_val))
                    bar.update(1)
                if on_epoch is not None:
                    on_epoch(row["epoch"], row["val_error"])
                stopped = _stop_reason(state, config)
                if group is not None:  # rank 0's verdict: every rank stops at the same epoch
                    stopped = group.verdict(stopped)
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
    state: TrainState, problem: Problem, say: Say, group: Group | None = None
) -> tuple[TrainState, dict[str, Any], bool]:
    """Train and validate one epoch: the state after it (not yet saved), its metrics row
    and whether it improved on the best validation error."""
    config, epoch = problem.config, state.epoch
    start = time.perf_counter()
    window = min(config.window_for_epoch(epoch), problem.sampler.max_window())
    terms, undone = _train_epoch(state, problem, window, say, group)
    val = _validate(state.model, problem, group)
    if not math.isfinite(val):
        raise TrainingDiverged(
            f"training diverged: the validation error is not finite at epoch {epoch} (try a "
            "smaller learning_rate or window)"
        )
    state.scheduler.step(val)
    improved = val < state.best_val
    seconds = state.seconds + time.perf_counter() - start
    if group is not None:  # rank 0's clock on every rank: all switch stage and stop together
        seconds = group.broadcast(seconds)
    new = state.replace(
        epoch=epoch + 1,
        best_val=val if improved else state.best_val,
        best_epoch=epoch if improved else state.best_epoch,
        best_state=copy.deepcopy(state.model.state_dict()) if improved else state.best_state,
        bad_epochs=0 if improved else state.bad_epochs + 1,
        seconds=seconds,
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
    state: TrainState, problem: Problem, window: int, say: Say, group: Group | None = None
) -> tuple[dict[str, float], int]:
    """``steps_per_epoch`` Adam steps: the mean of each loss term over the good steps, and
    how many steps were undone. Under torchrun each rank trains on its part of every batch
    (all draw the whole batch from the same generator) and the gradients are averaged."""
    config, model, optimizer = problem.config, state.model, state.optimizer
    model.train()
    source = problem.zero_sampler if state.stage == "stage1" else problem.sampler
    window = min(window, source.max_window())
    loss_weights: LossWeights = config.loss
    if state.stage == "stage1":
        # With u = 0, v = gamma(x) and beta plays no part; L4 waits for stage 2.
        loss_weights = dataclasses.replace(loss_weights, a4=0.0)
    params = [p for param_group in optimizer.param_groups for p in param_group["params"]]
    last_good = Snapshot(optimizer)
    part, share = None, 1.0
    if group is not None:
        part = group.shard(config.batch_size)
        share = (part[1] - part[0]) / config.batch_size
    sums: dict[str, float] = {}
    done = undone = streak = 0
    for _ in range(config.steps_per_epoch):
        x, u = source.sample(
            config.batch_size, window, state.rng, part, early_fraction=config.early_windows
        )
        terms = _step(model, optimizer, params, x, u, problem, loss_weights, group, share)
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
    group: Group | None = None,
    share: float = 1.0,
) -> dict[str, float] | None:
    """One Adam step on a batch: the loss terms, or None when the loss, the gradient or the
    new weights are not finite (the weights may then be spoiled: restore them).

    Under torchrun the batch is this rank's ``share`` of the global one; the gradients and
    terms are averaged over the ranks before clipping, so every rank takes the same step.
    """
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
    shared = None
    if group is None:
        if not bool(torch.isfinite(terms.total)):
            return None
        terms.total.backward()
    else:
        # Every rank takes part in the all-reduce, also with a non-finite loss: that is how
        # all of them learn of it and undo the step together.
        if bool(torch.isfinite(terms.total)):
            terms.total.backward()
        shared = group.average(params, terms, share)
        if shared is None:
            return None
    norm = torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
    if not bool(torch.isfinite(norm)):
        return None
    optimizer.step()
    if not all(bool(torch.isfinite(p).all()) for p in params):
        return None
    return terms.as_floats() if shared is None else shared


def _save_epoch(
    folder: RunFolder, problem: Problem, state: TrainState, row: dict[str, Any], improved: bool
) -> None:
    """Log the row, then save the last and (if better) the best checkpoint.

    The row goes first: if the process dies before the checkpoint, resuming drops it and
    runs that epoch again; the last checkpoint also carries it, to repair a log that lost
    it. The last checkpoint goes before the best: resuming takes the best weights from the
    last one when the best checkpoint is older than the best epoch it records.
    """
    info = {**_checkpoint_info(problem, state), "row": row}
    folder.append_metrics(row)
    with folder.writing(folder.last):
        save_checkpoint(folder.last, state.model, {**info, "kind": "last"}, state.optimizer)
    if improved:
        with folder.writing(folder.best):
            save_checkpoint(folder.best, state.model, {**info, "kind": "best"})


def _checkpoint_info(problem: Problem, state: TrainState) -> dict[str, Any]:
    """What a checkpoint records besides the weights: the data, and the training state."""
    return {
        "state_names": list(problem.dataset.state_names),
        "system": problem.dataset.system,
        "eps3": problem.eps3,
        "data_fingerprint": problem.fingerprint,
        **state.info(),
    }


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
    group: Group | None = None,
) -> TrainingResult:
    """The best model, in eval mode, and the run's summary."""
    state.model.load_state_dict(state.best_state)
    state.model.eval()
    if folder is not None:

        def summary() -> None:
            payload = run_summary(state, problem, initial_val, stopped)
            if group is not None:
                payload["processes"] = group.world_size
            folder.write_summary(payload)

        _on_main(group, summary)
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


def _validate(model: FLNet, problem: Problem, group: Group | None) -> float:
    """The validation error; under torchrun each rank predicts its share of the validation
    trajectories and the ranks sum the share-weighted means (the same value on all)."""
    if group is None:
        return validation_error(model, problem.x_val, problem.u_val)
    total = len(problem.x_val)
    lo, hi = group.shard(total)
    part = 0.0
    if hi > lo:
        error = validation_error(model, problem.x_val[lo:hi], problem.u_val[lo:hi])
        part = error * ((hi - lo) / total)
    return group.sum(part)


def _noting_interrupts(group: Group | None) -> AbstractContextManager[None]:
    """Under torchrun, Ctrl-C marks the rank and the ranks stop together at the next step
    (:meth:`~flinn.training.distributed.Group.noting_interrupts`); else it raises as usual."""
    return nullcontext() if group is None else group.noting_interrupts()


def _on_main(group: Group | None, action: Callable[[], T]) -> T:
    """``action()`` here, or under torchrun on rank 0 with its outcome (a value or an
    error) shared by every rank."""
    return action() if group is None else group.from_main(action)


@contextmanager
def _hold(folder: RunFolder, group: Group | None, *, new: bool) -> Iterator[None]:
    """Lock the run folder for the block: here, or on rank 0 with every rank told whether
    it could (a folder in use or not empty stops them all)."""
    if group is None:
        with folder.hold(new=new):
            yield
        return
    with ExitStack() as stack:

        def enter() -> None:
            stack.enter_context(folder.hold(new=new))

        group.from_main(enter)
        yield


def _check_ranks_share(problem: Problem, group: Group) -> None:
    """Every rank must train on the same data, each on a non-empty part of every batch."""
    if problem.config.batch_size < group.world_size:
        raise ConfigError(
            f"batch_size = {problem.config.batch_size} is split across {group.world_size} "
            "processes: it must be at least the number of processes"
        )
    group.agree("training data", problem.fingerprint)


def _state_digest(state: TrainState) -> str:
    """SHA-256 of the weights, Adam's state and the window RNG (to check ranks agree)."""
    h = hashlib.sha256()
    tensors = list(state.model.state_dict().values())
    for entries in state.optimizer.state.values():
        tensors.extend(v for v in entries.values() if isinstance(v, torch.Tensor))
    for tensor in tensors:
        h.update(tensor.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy())
    h.update(repr(state.rng.bit_generator.state).encode())
    return h.hexdigest()


def _silent(message: str) -> None:
    """Where the ranks other than 0 send their messages (rank 0 prints the same ones)."""


def _bar_terms(row: dict[str, Any], problem: Problem, best: float) -> dict[str, str]:
    """What the progress bar shows after an epoch: the terms that move.

    Not the total: in their good regimes L2 and L3 are the constants ``1/eps2`` and
    ``eps3``, so ``a2 L2`` (1.0 by default) buries the fit. An engineer watches the
    prediction error L1 (and L5, the one-step term, where it is weighted) fall and the
    validation error follow; a barrier is named only while it steers the fit (the
    controllability or ``|v|`` left its safe range), since that is worth knowing at once.
    """
    config = problem.config
    terms = {"l1": f"{row['l1']:.3g}"}
    if config.loss.a5 > 0:
        terms["l5"] = f"{row['l5']:.3g}"
    terms.update(val=f"{row['val_error']:.3g}", best=f"{best:.3g}", m=str(row["window"]))
    active = [
        name
        for name, value, floor, weight in (
            ("L2", row["l2"], 1.0 / config.eps2, config.loss.a2),
            ("L3", row["l3"], problem.eps3, config.loss.a3),
        )
        if weight > 0 and value > floor * (1.0 + 1e-6)
    ]
    if active:
        terms["barrier"] = "+".join(active)
    return terms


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
