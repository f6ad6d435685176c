"""Hyper-parameter search over :class:`TrainConfig` with Optuna (``flinn tune``).

Each trial draws a configuration from :data:`SEARCH_SPACE` (a TPE sampler) on top of a base
configuration, trains a normal run folder ``<out>/trials/<number>/`` and scores it by its best
validation error: the mean ``|x_hat - x| / std_x`` on the validation split that the trainer
holds out of the *training* data, so no test trajectory ever steers the search. Every epoch's
validation error is reported to the trial, and a median pruner stops trials that fall behind
(only once a trial's window curriculum is over, since short windows validate worse).

The study lives in an Optuna storage: by default a journal file in the output folder, or any
storage URL (``sqlite:///tune.db``, ``postgresql://...``) or journal file path, so several
processes on one or many machines can add trials to one study. The output folder gets
``best_config.toml`` (loadable with ``flinn train --config``) and ``provenance.json`` (the
search space, the trial counts, the best score, the data and the versions), both rewritten
after every trial.

Optuna is optional (``pip install 'flinn[tune]'``) and imported only when a search starts.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import math
import os
import re
import socket
import time
import warnings
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType, ModuleType
from typing import Any

import numpy as np

from .._version import __version__
from ..atomic import atomic_write_text, temporary_files
from ..data import Dataset
from ..errors import ArgumentError, ConfigError, FlinnError, TrainingDiverged
from ..systems import ControlAffineSystem, get_system
from .config import TrainConfig
from .lock import worker_slot
from .problem import check_training_data, dataset_fingerprint
from .run_folder import RunFolder
from .toml_format import dumps
from .trainer import train

__all__ = [
    "BEST_CONFIG",
    "PROVENANCE",
    "SEARCH_SPACE",
    "Categorical",
    "Float",
    "Int",
    "TuneResult",
    "Widths",
    "apply_params",
    "default_study_name",
    "require_optuna",
    "space_to_dict",
    "suggest_config",
    "tune",
]


@dataclass(frozen=True)
class Float:
    """A float in ``[low, high]``, uniform or (``log``) log-uniform."""

    low: float
    high: float
    log: bool = False

    def suggest(self, trial: Any, name: str) -> float:
        return trial.suggest_float(name, self.low, self.high, log=self.log)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "float", "low": self.low, "high": self.high, "log": self.log}


@dataclass(frozen=True)
class Int:
    """An integer in ``[low, high]`` (both included)."""

    low: int
    high: int
    log: bool = False

    def suggest(self, trial: Any, name: str) -> int:
        return trial.suggest_int(name, self.low, self.high, log=self.log)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "int", "low": self.low, "high": self.high, "log": self.log}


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

#: Files of the output folder.
PROVENANCE = "provenance.json"
BEST_CONFIG = "best_config.toml"
JOURNAL = "study.journal"
DATA = "data.npz"
TRIALS = "trials"

#: The default pruner: the median rule, once this many trials have finished.
PRUNER_STARTUP_TRIALS = 5

#: What an output folder may hold before provenance.json exists (a concurrent first start).
_TUNE_FILES = frozenset({PROVENANCE, BEST_CONFIG, JOURNAL, JOURNAL + ".lock", DATA, TRIALS})
_STUDY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
#: The lock file of one worker number (:func:`~flinn.training.lock.worker_slot`).
_WORKER_LOCK = re.compile(r"\.worker-[0-9]+\.lock")
_OBJECTIVE = (
    "best validation error of the run: mean |x_hat - x| / std_x, open loop, on the validation "
    "split held out of the training data"
)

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


def require_optuna() -> ModuleType:
    """The optuna module, or a one-line FlinnError that names the extra to install."""
    try:
        return importlib.import_module("optuna")
    except ImportError:
        raise FlinnError("flinn tune needs Optuna (>= 3.6): pip install 'flinn[tune]'") from None


def default_study_name(system: str | None, data: str | Path | None) -> str:
    """The study name when none is given: the system's name, else the data file's stem
    (characters a name may not hold become ``-``)."""
    stem = system.lower() if system else Path(data or "flinn").stem
    name = re.sub(r"[^A-Za-z0-9._-]", "-", stem).lstrip("._-")[:100]
    return name or "flinn"


def space_to_dict(space: Mapping[str, Parameter]) -> dict[str, dict[str, Any]]:
    """The search space as plain JSON-ready data (what provenance.json records)."""
    return {name: spec.to_dict() for name, spec in space.items()}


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
            wrote (then its trials continue there).
        system: a built-in system name: its paper training set is simulated (with
            ``config.seed``) and saved as ``<out>/data.npz``. Exactly one of ``system`` and
            ``data`` is given.
        data: a ``.npz`` or ``.csv`` file of logged trajectories to tune on.
        config: the base configuration (default :class:`TrainConfig`); ``epochs`` and
            ``max_minutes`` are each trial's budget, ``seed`` seeds every trial's split and
            weights (so trials differ only in the searched fields).
        study: the study's name in the storage.
        storage: an Optuna storage URL (``sqlite:///...``, ``postgresql://...``) or a journal
            file path (default: ``<out>/study.journal``). Several processes may share one.
        space: what to search (default :data:`SEARCH_SPACE`).
        pruner: an Optuna pruner (default: ``MedianPruner`` after
            :data:`PRUNER_STARTUP_TRIALS` trials).
        device: as for :func:`~flinn.training.train`.
        log: where the one line per trial goes (default: print).

    Raises:
        FlinnError: Optuna is missing, an argument is wrong, the data cannot be trained on,
            or the study was searched on other data.
    """
    optuna = require_optuna()
    say = log or print
    base = config or TrainConfig()
    _check_arguments(trials, system, data, study, base, space)
    out = Path(out)
    where = _storage_label(storage, out)
    _check_out(out, study, where)
    dataset, chosen, source = _training_data(system, data, base, say)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    with _quiet(optuna):
        try:
            the_study = _open_study(optuna, study, storage, out, pruner)
            _claim(the_study, source["fingerprint"], space, where)
        except BaseException:
            if created:  # refused before any trial: leave nothing behind
                with contextlib.suppress(OSError):
                    out.rmdir()
            raise
        data_file = Path(data).resolve() if data is not None else _keep_simulated(dataset, out)
        source = {"data": str(data_file), **source}
        setup = _Setup(
            optuna, base, space, dataset, data_file, chosen, out, study, where, source, device
        )
        ran = [0]

        def after_trial(s: Any, frozen: Any) -> None:
            ran[0] += 1
            say(_trial_line(optuna, s, frozen))
            _write_outputs(setup, s, pruner)

        with worker_slot(out) as worker:
            existing = len(the_study.get_trials(deepcopy=False))
            the_study.sampler = optuna.samplers.TPESampler(
                seed=_sampler_seed(base.seed, existing, worker, shared=storage is not None)
            )
            _write_outputs(setup, the_study, pruner)
            try:
                the_study.optimize(
                    lambda trial: _objective(setup, trial, say),
                    n_trials=trials,
                    catch=(TrainingDiverged,),
                    callbacks=[after_trial],
                    gc_after_trial=False,
                )
            finally:
                summary = _write_outputs(setup, the_study, pruner)
    counts = summary["trials"]
    best = summary["best"]
    return TuneResult(
        study=study,
        storage=where,
        out=out,
        ran=ran[0],
        complete=counts["complete"],
        pruned=counts["pruned"],
        failed=counts["failed"],
        best_trial=best["trial"] if best else None,
        best_value=best["validation_error"] if best else None,
        best_config=out / BEST_CONFIG if best else None,
        provenance=out / PROVENANCE,
    )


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
    fields = base.to_dict()
    for key in space:
        _field(fields, key)


def _training_data(
    system: str | None, data: str | Path | None, base: TrainConfig, say: Say
) -> tuple[Dataset, ControlAffineSystem | None, dict[str, Any]]:
    """The data every trial trains on, the system behind them (if flinn knows it), and
    what provenance.json says of them; checked as training would check them."""
    if data is not None:
        dataset = Dataset.load(data)
        chosen = _known_system(dataset.system)
        origin = {"file": str(Path(data).resolve())}
    else:
        from ..generation import simulate_dataset

        chosen = _system(system)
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


@contextlib.contextmanager
def _quiet(optuna: ModuleType) -> Iterator[None]:
    """Optuna's own log down to errors for the block: the one line per trial is ours."""
    previous = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    try:
        yield
    finally:
        optuna.logging.set_verbosity(previous)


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
    storage: str
    source: dict[str, Any]
    device: str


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
                default_state_weights=_paper_weights(setup.system),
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
            trial.set_user_attr("error", _first_line(exc))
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


def _write_outputs(setup: _Setup, study: Any, pruner: Any) -> dict[str, Any]:
    """Rewrite provenance.json and best_config.toml from the study's trials (all processes);
    the provenance written."""
    state = setup.optuna.trial.TrialState
    trials = study.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == state.COMPLETE and t.value is not None]
    best = min(complete, key=lambda t: t.value) if complete else None
    payload: dict[str, Any] = {
        "flinn_version": __version__,
        "optuna_version": setup.optuna.__version__,
        "study": setup.study,
        "storage": setup.storage,
        "objective": _OBJECTIVE,
        "direction": "minimize",
        "sampler": "TPESampler",
        "pruner": _pruner_label(pruner),
        "search_space": space_to_dict(setup.space),
        "base_config": setup.base.to_dict(),
        "data": setup.source,
        "trials": {
            "total": len(trials),
            "complete": len(complete),
            "pruned": sum(t.state == state.PRUNED for t in trials),
            "failed": sum(t.state == state.FAIL for t in trials),
            "running": sum(t.state == state.RUNNING for t in trials),
        },
        "best": None,
        "every_trial": [
            {
                "trial": t.number,
                "state": t.state.name.lower(),
                "validation_error": t.value,
                "run_dir": t.user_attrs.get("run_dir"),
            }
            for t in trials
        ],
        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    config = _trial_config(best) if best is not None else None
    if best is not None:
        payload["best"] = {
            "trial": best.number,
            "validation_error": best.value,
            "params": dict(best.params),
            "run_dir": best.user_attrs.get("run_dir"),
            "epochs": best.user_attrs.get("epochs"),
            "best_config": BEST_CONFIG if config is not None else None,
        }
    if config is not None:
        _write_best_config(setup.out / BEST_CONFIG, config, best.number, setup.study, best.value)
    atomic_write_text(setup.out / PROVENANCE, json.dumps(payload, indent=2) + "\n")
    return payload


def _trial_config(trial: Any) -> TrainConfig | None:
    """The configuration a trial trained with (None for a trial flinn did not run)."""
    recorded = trial.user_attrs.get("config")
    if not isinstance(recorded, dict):
        return None
    try:
        return TrainConfig.from_dict(recorded)
    except FlinnError:
        return None


def _write_best_config(
    path: Path, config: TrainConfig, number: int, study: str, value: float
) -> None:
    header = (
        "# flinn training configuration (edit and pass back with --config)\n"
        f"# the best trial ({number}) of flinn tune study {study!r}: validation error "
        f"{value:.6g}\n"
        "# epochs and max_minutes are the search's per-trial budget: raise them for a full run\n"
    )
    body = dumps(
        config.to_dict(),
        comments={
            "loss": "L = a1 L1 + a2 L2 + a3 L3 + a4 L4 + a5 L5 (L5: one-step term)",
            "model": "architecture",
        },
    )
    atomic_write_text(path, header + body)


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


def _open_study(optuna: ModuleType, name: str, storage: str | None, out: Path, pruner: Any) -> Any:
    """Create the study or load it (``load_if_exists``): the way processes share one."""
    if pruner is None:
        pruner = optuna.pruners.MedianPruner(n_startup_trials=PRUNER_STARTUP_TRIALS)
    try:
        with warnings.catch_warnings():
            # Optuna 3.x marks the journal storage experimental; it is the documented way
            # to share a study through a file.
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            backend = _storage(optuna, storage, out)
            return optuna.create_study(
                study_name=name,
                storage=backend,
                pruner=pruner,
                direction="minimize",
                load_if_exists=True,
            )
    except FlinnError:
        raise
    except Exception as exc:  # a bad URL, a missing database driver, a refused connection
        raise ArgumentError(
            f"cannot open the study storage {_mask(storage or '')}: {_first_line(exc)}"
        ) from None


def _storage(optuna: ModuleType, storage: str | None, out: Path) -> Any:
    """An Optuna storage: a URL as it is, else a journal file (``<out>/study.journal``)."""
    if storage is not None and "://" in storage:
        return optuna.storages.RDBStorage(storage)
    path = Path(storage) if storage is not None else out / JOURNAL
    if storage is not None and path.is_dir():
        raise ArgumentError(f"--storage {storage} is a folder: give a journal file or a URL")
    path.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(ImportError):  # optuna >= 4
        journal = importlib.import_module("optuna.storages.journal")
        return optuna.storages.JournalStorage(journal.JournalFileBackend(str(path)))
    return optuna.storages.JournalStorage(optuna.storages.JournalFileStorage(str(path)))


def _claim(study: Any, fingerprint: str, space: Mapping[str, Parameter], where: str) -> None:
    """Record the data and the search space in a new study; refuse a study of other data
    (trials on different data have scores that cannot be compared)."""
    attrs = study.user_attrs
    recorded = attrs.get("data_fingerprint")
    if recorded is None:
        study.set_user_attr("data_fingerprint", fingerprint)
        study.set_user_attr("search_space", space_to_dict(space))
        study.set_user_attr("flinn_version", __version__)
    elif recorded != fingerprint:
        raise ArgumentError(
            f"study {study.study_name!r} in {where} was searched on other data (fingerprint "
            f"{str(recorded)[:12]}..., these data {fingerprint[:12]}...): give another --study"
        )


def _check_out(out: Path, study: str, where: str) -> None:
    """The output folder must be new, empty, or this study's (flinn never writes into a
    folder of yours, nor mixes two studies' trials in one folder)."""
    if not out.exists():
        for parent in out.parents:
            if parent.is_dir():
                break
            if parent.exists():
                raise ArgumentError(f"--out {out}: {parent} is a file, not a folder")
        return
    if not out.is_dir():
        raise ArgumentError(f"--out {out} is a file: give a folder")
    provenance = out / PROVENANCE
    if provenance.is_file():
        try:
            recorded = json.loads(provenance.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            raise ArgumentError(
                f"{provenance} is not readable JSON: choose another --out"
            ) from None
        if not isinstance(recorded, dict):
            recorded = {}
        if (recorded.get("study"), recorded.get("storage")) != (study, where):
            raise ArgumentError(
                f"{out} holds the search of study {recorded.get('study')!r} in "
                f"{recorded.get('storage')}: continue it with the same --study and --storage, "
                "or choose another --out"
            )
        return
    temporary = {p.name for p in temporary_files(out)}
    extra = sorted(
        p.name
        for p in out.iterdir()
        if p.name not in _TUNE_FILES | temporary and not _WORKER_LOCK.fullmatch(p.name)
    )
    if extra:
        shown = ", ".join(extra[:3]) + (", ..." if len(extra) > 3 else "")
        raise ArgumentError(
            f"{out} is not empty and not a flinn tune folder ({shown}): choose a new or empty "
            "folder for --out"
        )


def _keep_simulated(dataset: Dataset, out: Path) -> Path:
    """Save simulated data as ``<out>/data.npz`` (once: a later call must simulate the same)."""
    path = (out / DATA).resolve()
    if path.is_file():
        if dataset_fingerprint(Dataset.load(path)) != dataset_fingerprint(dataset):
            raise ArgumentError(
                f"{path} holds other data than this call simulates (another system or "
                "seed?): choose another --out"
            )
        return path
    dataset.save(path)
    return path


def _field(data: dict[str, Any], key: str) -> tuple[dict[str, Any], str]:
    """The table of a config dict that holds the dotted ``key``, and the field's name."""
    head, _, name = key.rpartition(".")
    table = data.get(head) if head else data
    if not isinstance(table, dict) or name not in table:
        raise ConfigError(f"search space key {key!r} is not a config field")
    return table, name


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


def _storage_label(storage: str | None, out: Path) -> str:
    if storage is None:
        return f"journal file {(out / JOURNAL).resolve()}"
    if "://" in storage:
        return _mask(storage)
    return f"journal file {Path(storage).resolve()}"


def _mask(url: str) -> str:
    """A storage URL without its password (it goes into provenance.json and messages)."""
    return re.sub(r"(://[^:/@]*):[^@/]*@", r"\1:***@", url)


def _pruner_label(pruner: Any) -> dict[str, Any]:
    if pruner is None:
        return {
            "name": "MedianPruner",
            "n_startup_trials": PRUNER_STARTUP_TRIALS,
            "after": "the trial's window curriculum",
        }
    return {"name": type(pruner).__name__, "after": "the trial's window curriculum"}


def _system(name: str) -> ControlAffineSystem:
    try:
        return get_system(name)
    except KeyError as exc:
        raise ArgumentError(exc.args[0] if exc.args else f"unknown system {name!r}") from None


def _known_system(name: str | None) -> ControlAffineSystem | None:
    """The built-in system a dataset names, for its paper L1 weights (None if unknown)."""
    if not name:
        return None
    try:
        return get_system(name)
    except KeyError:
        return None


def _paper_weights(system: ControlAffineSystem | None) -> tuple[float, ...] | None:
    paper = getattr(system, "paper", None)
    return paper.state_weights if paper is not None else None


def _label(widths: tuple[int, ...]) -> str:
    return "x".join(str(w) for w in widths)


def _short(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__
