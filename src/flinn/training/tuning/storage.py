"""Where a study lives: an Optuna storage URL or a journal file, opened so that many workers
can start on it together and a dead worker's trial does not stay "running".

Optuna is optional (``pip install 'flinn[tune]'``): it is imported only inside these functions.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import random
import re
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

from ...errors import ArgumentError, FlinnError

__all__ = [
    "GRACE_SECONDS",
    "HEARTBEAT_SECONDS",
    "JOURNAL",
    "MAX_RETRIES",
    "mask",
    "open_study",
    "quiet",
    "require_optuna",
    "storage_label",
]

#: The default storage's file in the output folder.
JOURNAL = "study.journal"
#: A running trial records a heartbeat this often (seconds) ...
HEARTBEAT_SECONDS = 10
#: ... and one silent for this long (seconds) is taken for dead: failed, and queued again.
GRACE_SECONDS = 30
#: How many times a trial whose worker died is queued again.
MAX_RETRIES = 3
#: Tries at opening a database whose schema another worker is creating at the same moment.
_SCHEMA_TRIES = 8

Say = Callable[[str], None]


def require_optuna() -> ModuleType:
    """The optuna module, or a one-line FlinnError that names the extra to install."""
    try:
        return importlib.import_module("optuna")
    except ImportError:
        raise FlinnError("flinn tune needs Optuna (>= 3.6): pip install 'flinn[tune]'") from None


@contextlib.contextmanager
def quiet(optuna: ModuleType) -> Iterator[None]:
    """Optuna's own log down to errors for the block: the one line per trial is ours."""
    previous = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    try:
        yield
    finally:
        optuna.logging.set_verbosity(previous)


def storage_label(storage: str | None, out: Path) -> str:
    """How messages and provenance.json name the storage (a URL without its password)."""
    if storage is None:
        return f"journal file {(out / JOURNAL).resolve()}"
    if "://" in storage:
        return mask(storage)
    return f"journal file {Path(storage).resolve()}"


def mask(url: str) -> str:
    """A storage URL without its password (it goes into provenance.json and messages)."""
    return re.sub(r"(://[^:/@]*):[^@/]*@", r"\1:***@", url)


def journal_path(storage: str | None, out: Path) -> Path | None:
    """The journal file of ``storage`` (None for a URL)."""
    if storage is not None and "://" in storage:
        return None
    return Path(storage) if storage is not None else out / JOURNAL


def open_study(
    optuna: ModuleType, name: str, storage: str | None, out: Path, pruner: Any, say: Say
) -> Any:
    """Create the study or load it (``load_if_exists``): the way processes share one.

    Trials whose worker died (no heartbeat for :data:`GRACE_SECONDS`) are failed, and queued
    again up to :data:`MAX_RETRIES` times, before this returns.

    Raises:
        ArgumentError: the storage cannot be opened (one line that names it).
    """
    where = storage_label(storage, out)
    try:
        with warnings.catch_warnings():
            # Optuna marks the journal storage and the heartbeat experimental; they are the
            # documented ways to share a study through a file and to notice a dead worker.
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            warnings.simplefilter("ignore", FutureWarning)
            backend = _storage(optuna, storage, out, say)
            study = optuna.create_study(
                study_name=name,
                storage=backend,
                pruner=pruner,
                direction="minimize",
                load_if_exists=True,
            )
            optuna.storages.fail_stale_trials(study)
            return study
    except FlinnError:
        raise
    except Exception as exc:  # a bad URL, a missing database driver, a refused connection
        raise ArgumentError(f"cannot open the study storage {where}: {first_line(exc)}") from None


def _storage(optuna: ModuleType, storage: str | None, out: Path, say: Say) -> Any:
    """An Optuna storage with a heartbeat: a URL's database, else a journal file."""
    path = journal_path(storage, out)
    if path is None:
        return _database(optuna, str(storage))
    if storage is not None and path.is_dir():
        raise ArgumentError(f"--storage {storage} is a folder: give a journal file or a URL")
    path.parent.mkdir(parents=True, exist_ok=True)
    from . import journal  # imports optuna

    note = journal.repair_journal(path)
    if note is not None:
        say(f"note: {note}")
    return journal.HeartbeatJournalStorage(
        journal.CrashSafeJournalFile(str(path), say=say),
        heartbeat_interval=HEARTBEAT_SECONDS,
        grace_period=GRACE_SECONDS,
        stale_callback=_retry(optuna),
    )


def _database(optuna: ModuleType, url: str) -> Any:
    """An RDBStorage of ``url`` with a heartbeat. Workers that start together on a new
    database race to create its tables ("table studies already exists"): the loser tries
    again once the winner's tables are there."""
    options: dict[str, Any] = {
        "heartbeat_interval": HEARTBEAT_SECONDS,
        "grace_period": GRACE_SECONDS,
    }
    accepted = inspect.signature(optuna.storages.RDBStorage).parameters
    key = "heartbeat_stale_trial_callback"
    options[key if key in accepted else "failed_trial_callback"] = _retry(optuna)
    for attempt in range(_SCHEMA_TRIES):
        try:
            return optuna.storages.RDBStorage(url, **options)
        except Exception as exc:
            if attempt == _SCHEMA_TRIES - 1 or not _schema_race(exc):
                raise
            time.sleep(random.uniform(0.05, 0.2) * (attempt + 1))
    raise AssertionError("unreachable")  # pragma: no cover


def _schema_race(exc: BaseException) -> bool:
    """Whether ``exc`` is what a worker gets when another creates the same tables."""
    text = str(exc).lower()
    return any(
        sign in text
        for sign in ("already exists", "database is locked", "unique constraint", "duplicate")
    )


def _retry(optuna: ModuleType) -> Any:
    """Optuna's callback that queues a dead worker's trial again (same parameters)."""
    storages = optuna.storages
    retry = getattr(storages, "RetryHeartbeatStaleTrialCallback", None)
    retry = retry or storages.RetryFailedTrialCallback
    return retry(max_retry=MAX_RETRIES)


def first_line(exc: BaseException) -> str:
    """The first line of ``exc``'s message (its type's name when it has none)."""
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__
