"""The search loop of ``flinn tune``: Optuna trials over :class:`TrainConfig`, each a run folder.

Each trial draws a configuration from the search space (:mod:`.space`, a TPE sampler) on top
of a base configuration, trains a normal run folder ``<out>/trials/<number>/`` and scores it
by its best validation error: the mean ``|x_hat - x| / std_x`` on the validation split that
the trainer holds out of the *training* data, so no test trajectory ever steers the search.
Every epoch's validation error is reported to the trial, and a median pruner stops trials that
fall behind (only once a trial's window curriculum is over, since short windows validate
worse).

The study lives in an Optuna storage (:mod:`.storage`), so several processes on one or many
machines can add trials to one study; the output folder gets ``best_config.toml`` and
``provenance.json`` (:mod:`.provenance`), rewritten after every trial.
"""

from __future__ import annotations

import math
import os
import re
import socket
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from ...data import Dataset
from ...errors import ArgumentError, ConfigError, TrainingDiverged
from ...systems import ControlAffineSystem
from ..config import TrainConfig
from ..lock import worker_slot
from ..problem import check_training_data, dataset_fingerprint, paper_state_weights
from ..run import known_system, named_system
from ..run_folder import RunFolder
from ..trainer import train
from .claims import BEST_CONFIG, PROVENANCE, TRIALS, check_out, claim, keep_simulated
from .provenance import PRUNER_STARTUP_TRIALS, Record, write_outputs
from .space import SEARCH_SPACE, Parameter, check_space, suggest_config
from .storage import first_line, open_study, quiet, require_optuna, storage_label

__all__ = ["TuneResult", "default_study_name", "tune"]

_STUDY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")

Say = Callable[[str], None]


@dataclass(frozen=True)
class TuneResult:
    """The state of a study after :func:`tune`.

    Attributes:
        study: the study's name; ``storage``: where it lives (passwords masked).
        out: the output folder; ``best_config``: its best_config.toml (None until a trial
            completes); ``provenance``: its provenance.json.
        ran: trials this call ran; ``complete``, ``pruned``, ``failed``: the study's counts
            over every process that added to it.
        best_trial, best_value: the complete trial with the lowest validation error.
    """

    study: str
    storage: str
    out: Path
    ran: int
    complete: int
    pruned: int
    failed: int
    best_trial: int | None
    best_value: float | None
    best_config: Path | None
    provenance: Path


def default_study_name(system: str | None, data: str | Path | None) -> str:
    """The study name when none is given: the system's name, else the data file's stem
    (characters a name may not hold become ``-``)."""
    stem = system.lower() if system else Path(data or "flinn").stem
    name = re.sub(r"[^A-Za-z0-9._-]", "-", stem).lstrip("._-")[:100]
    return name or "flinn"


def tune(
    trials: int,
    out: str | Path,
    *,
    system: str | None = None,
    data: str | Path | None = None,
    config: TrainConfig | None = None,
    study: str = "flinn",
    storage: str | None = None,
    space: Mapping[str, Parameter] = SEARCH_SPACE,
    pruner: Any = None,
    device: str = "auto",
    log: Say | None = None,
) -> TuneResult:
    """Run ``trials`` more trials of the study ``study`` and write the output folder.

    Args:
        trials: how many trials this call runs (the study may already hold others).
        out: the output folder: new, empty, or one that an earlier call of the same study
            wrote (then its trials continue there). Workers started together may share it.
        system: a built-in system name: its paper training set is simulated (with
            ``config.seed``) and saved as ``<out>/data.npz``. Exactly one of ``system`` and
            ``data`` is given.
        data: a ``.npz`` or ``.csv`` file of logged trajectories to tune on.
        config: the base configuration (default :class:`TrainConfig`); ``epochs`` and
            ``max_minutes`` are each trial's budget, ``seed`` seeds every trial's split and
            weights (so trials differ only in the searched fields). A study continues only
            with the base configuration it began with.
        study: the study's name in the storage.
        storage: an Optuna storage URL (``sqlite:///...``, ``postgresql://...``) or a journal
            file path (default: ``<out>/study.journal``). Several processes may share one;
            a trial whose process died is failed and queued again when a worker next starts
            a trial (:data:`~flinn.training.tuning.storage.GRACE_SECONDS` after it died).
        space: what to search (default :data:`SEARCH_SPACE`).
        pruner: an Optuna pruner (default: ``MedianPruner`` after
            :data:`PRUNER_STARTUP_TRIALS` trials).
        device: as for :func:`~flinn.training.train`.
        log: where the one line per trial goes (default: print).

    Raises:
        FlinnError: Optuna is missing, an argument is wrong, the data cannot be trained on,
            or the study was searched on other data or with another base configuration.
    """
    optuna = require_optuna()
    say = log or print
    base = config or TrainConfig()
    _check_arguments(trials, system, data, study, base, space)
    out = Path(out)
    where = storage_label(storage, out)
    check_out(out, study, where)
    dataset, chosen, source = _training_data(system, data, base, say)
    with quiet(optuna):
        # Nothing is created before the study accepts these data and this configuration
        # (only the default journal, which lives in ``out``, needs the folder first).
        the_study = open_study(optuna, study, storage, out, _pruner(optuna, pruner), say)
        claim(the_study, source["fingerprint"], space, base, where)
        out.mkdir(parents=True, exist_ok=True)  # safe when workers start together
        data_file = Path(data).resolve() if data is not None else keep_simulated(dataset, out)
        source = {"data": str(data_file), **source}
        record = Record(optuna.__version__, study, where, space, base, source, pruner)
        setup = _Setup(optuna, base, space, dataset, data_file, chosen, out, study, device)
        shared = storage is not None
        summary, ran = _search(setup, record, the_study, trials, shared=shared, say=say)
    counts, best = summary["trials"], summary["best"]
    return TuneResult(
        study=study,
        storage=where,
        out=out,
        ran=ran,
        complete=counts["complete"],
        pruned=counts["pruned"],
        failed=counts["failed"],
        best_trial=best["trial"] if best else None,
        best_value=best["validation_error"] if best else None,
        best_config=out / BEST_CONFIG if best else None,
        provenance=out / PROVENANCE,
    )


@dataclass(frozen=True)
class _Setup:
    """What every trial of one :func:`tune` call shares."""

    optuna: ModuleType
    base: TrainConfig
    space: Mapping[str, Parameter]
    dataset: Dataset
    data_file: Path
    system: ControlAffineSystem | None
    out: Path
    study: str
    device: str


def _search(
    setup: _Setup, record: Record, study: Any, trials: int, *, shared: bool, say: Say
) -> tuple[dict[str, Any], int]:
    """Run ``trials`` trials as one worker of ``setup.out``; the last provenance and how many
    trials ran."""
    optuna = setup.optuna
    state = optuna.trial.TrialState
    ran = [0]

    def after_trial(s: Any, frozen: Any) -> None:
        ran[0] += 1
        say(_trial_line(optuna, s, frozen))
        write_outputs(record, s, setup.out, state)

    with worker_slot(setup.out) as worker:
        existing = len(study.get_trials(deepcopy=False))
        study.sampler = optuna.samplers.TPESampler(
            seed=_sampler_seed(setup.base.seed, existing, worker, shared=shared)
        )
        write_outputs(record, study, setup.out, state)
        try:
            study.optimize(
                lambda trial: _objective(setup, trial, say),
                n_trials=trials,
                catch=(TrainingDiverged,),
                callbacks=[after_trial],
                gc_after_trial=False,
            )
        finally:
            summary = write_outputs(record, study, setup.out, state)
    return summary, ran[0]


def _pruner(optuna: ModuleType, pruner: Any) -> Any:
    if pruner is None:
        return optuna.pruners.MedianPruner(n_startup_trials=PRUNER_STARTUP_TRIALS)
    return pruner


def _check_arguments(
    trials: Any,
    system: str | None,
    data: str | Path | None,
    study: Any,
    base: TrainConfig,
    space: Mapping[str, Parameter],
) -> None:
    """Refuse, before any work, what :func:`tune` cannot run."""
    if not (isinstance(trials, int) and not isinstance(trials, bool) and trials >= 1):
        raise ArgumentError(f"--trials must be a positive integer, got {trials!r}")
    if (system is None) == (data is None):
        raise ArgumentError("give exactly one of --system (simulate its data) and --data FILE")
    if not (isinstance(study, str) and _STUDY_NAME.fullmatch(study)):
        raise ArgumentError(
            f"--study must be a name of letters, digits, '.', '_' or '-', got {study!r}"
        )
    if base.strategy != "joint":
        raise ConfigError('flinn tune searches joint training: set strategy = "joint"')
    check_space(base, space)


def _training_data(
    system: str | None, data: str | Path | None, base: TrainConfig, say: Say
) -> tuple[Dataset, ControlAffineSystem | None, dict[str, Any]]:
    """The data every trial trains on, the system behind them (if flinn knows it), and
    what provenance.json says of them; checked as training would check them."""
    if data is not None:
        dataset = Dataset.load(data)
        chosen = known_system(dataset.system)
        origin = {"file": str(Path(data).resolve())}
    else:
        from ...generation import simulate_dataset

        chosen = named_system(system)
        say(f"simulating the paper's training set for {chosen.name} (seed {base.seed}) ...")
        dataset = simulate_dataset(chosen, seed=base.seed)
        origin = {"simulated": f"{chosen.name} paper training set, seed {base.seed}"}
    check_training_data(dataset, base)
    source = {
        "fingerprint": dataset_fingerprint(dataset),
        "trajectories": dataset.num_trajectories,
        "system": dataset.system,
        **origin,
    }
    return dataset, chosen, source


def _objective(setup: _Setup, trial: Any, say: Say) -> float:
    """Train one trial's run folder; its best validation error (pruned: TrialPruned)."""
    optuna = setup.optuna
    config = suggest_config(trial, setup.base, setup.space)
    run_dir = setup.out / TRIALS / str(trial.number)
    trial.set_user_attr("config", config.to_dict())
    trial.set_user_attr("run_dir", str(run_dir.resolve()))

    def on_epoch(epoch: int, val: float) -> None:
        trial.report(val, epoch)
        # Short curriculum windows validate worse than the full window at the same skill,
        # so a trial is only compared with others once its curriculum is over.
        if config.window_for_epoch(epoch) >= config.window and trial.should_prune():
            raise optuna.TrialPruned(f"pruned at epoch {epoch} (validation error {val:.4g})")

    folder = RunFolder(run_dir)
    with folder.hold(new=True, allow_inputs=False):
        folder.write_json(folder.source, _run_source(setup, trial.number))
        try:
            result = train(
                setup.dataset,
                config,
                run_dir,
                default_state_weights=paper_state_weights(setup.system),
                device=setup.device,
                progress=False,
                log=lambda message: say(f"trial {trial.number}: {message}"),
                on_epoch=on_epoch,
            )
        except optuna.TrialPruned as exc:
            summary = folder.read_summary()
            folder.write_summary({**summary, "stopped": "pruned", "error": str(exc)})
            raise
        except TrainingDiverged as exc:
            trial.set_user_attr("error", first_line(exc))
            raise
    if result.stopped == "interrupted":
        raise KeyboardInterrupt  # Optuna records the trial as failed and stops the study
    trial.set_user_attr("epochs", len(result.history))
    trial.set_user_attr("best_epoch", result.best_epoch)
    return result.best_validation_error


def _run_source(setup: _Setup, number: int) -> dict[str, Any]:
    """A trial's source.json: the data (relative when it lives in the output folder, so the
    folder can move), the system, and the study it belongs to: ``flinn train --resume``
    continues it like any run."""
    data = str(setup.data_file)
    if setup.data_file.parent == setup.out.resolve():
        data = str(Path("..", "..", setup.data_file.name))
    source: dict[str, Any] = {"data": data, "tune": {"study": setup.study, "trial": number}}
    if setup.system is not None:
        source["system"] = setup.system.name
    return source


def _trial_line(optuna: ModuleType, study: Any, frozen: Any) -> str:
    """One line of progress for a finished trial."""
    state = optuna.trial.TrialState
    seconds = frozen.duration.total_seconds() if frozen.duration is not None else math.nan
    if frozen.state == state.COMPLETE:
        epochs = frozen.user_attrs.get("epochs", "?")
        what = f"validation error {frozen.value:.4g} ({epochs} epochs, {seconds:.1f} s)"
    elif frozen.state == state.PRUNED:
        steps = frozen.intermediate_values
        last = max(steps) if steps else -1
        shown = f" ({steps[last]:.4g})" if steps else ""
        what = f"pruned at epoch {last}{shown} after {seconds:.1f} s"
    else:
        what = f"failed: {frozen.user_attrs.get('error', 'see the run folder')}"
    complete = [t for t in study.get_trials(deepcopy=False, states=(state.COMPLETE,))]
    best = min(complete, key=lambda t: t.value) if complete else None
    lead = f"best {best.value:.4g} (trial {best.number})" if best is not None else "no best yet"
    params = " ".join(f"{k}={_short(v)}" for k, v in frozen.params.items())
    return f"trial {frozen.number}: {what}; {lead} | {params}"


def _sampler_seed(seed: int, existing: int, worker: int = 0, shared: bool = False) -> int:
    """TPE's seed: from the config's seed and the trials already in the study, so a call
    that continues a study does not replay the first call's random start.

    A lone process on the default storage (``worker`` 0 of its ``out``, see
    :func:`~flinn.training.lock.worker_slot`) gets a seed that repeats on any machine. A
    second worker in the same ``out``, or any process on a ``shared`` storage, also mixes in
    its worker number, process id and host name, so that processes that search one study
    together do not draw the same trials (their order depends on timing anyway).
    """
    entropy = [seed, existing]
    if worker or shared:
        entropy += [worker, os.getpid(), zlib.crc32(socket.gethostname().encode())]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def _short(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)
