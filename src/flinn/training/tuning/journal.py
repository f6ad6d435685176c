"""The journal-file study storage, made safe against crashes: torn records and dead workers.

Optuna's :class:`~optuna.storages.journal.JournalFileBackend` appends one JSON line per
operation under a lock file. A process killed in the middle of an append leaves a last line
without its line end; Optuna skips such a line when it reads, but its next append is glued
onto it, and from then on every read fails with a ``JSONDecodeError``. Here:

- :func:`repair_journal` checks the file when a search opens it: a torn last line is cut off
  (or, when the crash only cut its line end, completed), a torn line with records glued after
  it is split, and anything else damaged is refused in one line. Whatever it changes, it
  first copies the original bytes to ``<journal>.torn-<time>``.
- :class:`CrashSafeJournalFile` does the same check under the lock before every append, so a
  worker never appends to a line that another worker's crash tore.
- :class:`HeartbeatJournalStorage` gives the journal the heartbeat Optuna gives
  :class:`~optuna.storages.RDBStorage`: every running trial records a time stamp every few
  seconds, and a trial whose stamp is older than the grace period is marked failed (and
  re-queued) when any worker starts its next trial.

This module imports Optuna at import time: import it only once Optuna is known to be there.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import optuna
from optuna.storages._heartbeat import BaseHeartbeat
from optuna.trial import FrozenTrial, TrialState

from ...errors import ArgumentError

try:  # optuna >= 4
    from optuna.storages.journal import JournalFileBackend, JournalFileSymlinkLock, JournalStorage
except ImportError:  # pragma: no cover - optuna 3.x
    from optuna.storages import JournalFileStorage as JournalFileBackend
    from optuna.storages import JournalFileSymlinkLock, JournalStorage

__all__ = ["HEARTBEAT_ATTR", "CrashSafeJournalFile", "HeartbeatJournalStorage", "repair_journal"]

#: The trial system attribute that holds a running trial's last heartbeat (seconds since
#: the epoch, the writer's clock).
HEARTBEAT_ATTR = "flinn:heartbeat"
#: How every record of Optuna's journal starts (``json.dumps`` of a dict whose first key is
#: the operation), so the start of a record glued onto a torn line can be found.
_RECORD_START = b'{"op_code":'

Say = Callable[[str], None]
StaleCallback = Callable[[Any, FrozenTrial], None]


@contextmanager
def _locked(lock: Any) -> Iterator[None]:
    lock.acquire()
    try:
        yield
    finally:
        lock.release()


def repair_journal(path: Path, lock: Any = None) -> str | None:
    """Make the journal file ``path`` readable, under its lock; what was done (None: nothing).

    Raises:
        ArgumentError: a line other than a torn one is damaged (the file is left as it is).
    """
    lock = lock or JournalFileSymlinkLock(str(path))
    with _locked(lock):
        if not path.is_file():
            return None
        data = path.read_bytes()
        lines = data.splitlines(keepends=True)
        fixed, notes = [], []
        for number, line in enumerate(lines, start=1):
            last = number == len(lines)
            if _is_record(line) and line.endswith(b"\n"):
                fixed.append(line)
            elif last and not line.endswith(b"\n"):
                fixed.append(line + b"\n" if _is_record(line) else b"")
                notes.append(
                    "its last line lacked its end (completed)"
                    if _is_record(line)
                    else f"its last record was torn by a crash (its {len(line)} bytes removed)"
                )
            else:
                record = _glued_record(line)
                if record is None:
                    raise ArgumentError(
                        f"{path} is damaged at line {number} (not an Optuna journal record): "
                        "move it away, or give another --storage"
                    )
                fixed.append(record)
                notes.append(f"line {number} held a torn record with another glued on (split)")
        if not notes:
            return None
        backup = _backup(path, data)
        _rewrite(path, b"".join(fixed))
        return f"{path}: {'; '.join(notes)}; the original is kept as {backup.name}"


def _is_record(line: bytes) -> bool:
    try:
        return isinstance(json.loads(line), dict)
    except (ValueError, RecursionError):
        return False


def _glued_record(line: bytes) -> bytes | None:
    """The complete record at the end of ``line`` (a torn record with another glued on)."""
    start = line.rfind(_RECORD_START)
    while start > 0:
        tail = line[start:]
        if tail.endswith(b"\n") and _is_record(tail):
            return tail
        start = line.rfind(_RECORD_START, 0, start)
    return None


def _backup(path: Path, data: bytes) -> Path:
    """Copy ``data`` (the journal's original bytes) next to it, under a new name."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    backup = path.with_name(f"{path.name}.torn-{stamp}")
    k = 1
    while backup.exists():
        k += 1
        backup = path.with_name(f"{path.name}.torn-{stamp}-{k}")
    with open(backup, "xb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    shutil.copystat(path, backup)
    return backup


def _rewrite(path: Path, data: bytes) -> None:
    """Replace the journal's bytes in place (its inode stays: other workers have it open)."""
    with open(path, "r+b") as fh:
        fh.write(data)
        fh.truncate(len(data))
        fh.flush()
        os.fsync(fh.fileno())


def _ends_torn(path: Path) -> bool:
    """Whether the file's last byte is not a line end (a crash tore its last record)."""
    with open(path, "rb") as fh:
        size = fh.seek(0, os.SEEK_END)
        if size == 0:
            return False
        fh.seek(size - 1)
        return fh.read(1) != b"\n"


class CrashSafeJournalFile(JournalFileBackend):
    """Optuna's journal file whose appends never land on a line a crash tore: under the lock,
    before appending, a torn last line is repaired as :func:`repair_journal` does."""

    def __init__(self, file_path: str, say: Say | None = None) -> None:
        self._flinn_path = Path(file_path)
        self._flinn_lock = JournalFileSymlinkLock(file_path)
        self._flinn_say = say
        super().__init__(file_path, lock_obj=self._flinn_lock)

    def append_logs(self, logs: list[dict[str, Any]]) -> None:
        text = "\n".join(json.dumps(log, separators=(",", ":")) for log in logs) + "\n"
        with _locked(self._flinn_lock):
            if _ends_torn(self._flinn_path):
                self._repair_tail()
            with open(self._flinn_path, "ab") as fh:
                fh.write(text.encode("utf-8"))
                fh.flush()
                os.fsync(fh.fileno())

    def _repair_tail(self) -> None:
        """Cut (or complete) the torn last line; the lock is held."""
        data = self._flinn_path.read_bytes()
        cut = data.rfind(b"\n") + 1
        tail = data[cut:]
        backup = _backup(self._flinn_path, data)
        _rewrite(self._flinn_path, data[:cut] + (tail + b"\n" if _is_record(tail) else b""))
        if self._flinn_say is not None:
            self._flinn_say(
                f"warning: {self._flinn_path} ended in a record torn by a crash: repaired "
                f"before appending (the original is kept as {backup.name})"
            )


class HeartbeatJournalStorage(JournalStorage, BaseHeartbeat):
    """A journal storage with Optuna's heartbeat (as :class:`~optuna.storages.RDBStorage`
    has it): a running trial whose last heartbeat is older than ``grace_period`` seconds is
    stale, and ``optimize`` fails it (then calls ``stale_callback``) before its next trial.

    The stamps are the writers' clocks, so machines that share one journal should keep their
    clocks within a small part of the grace period.
    """

    def __init__(
        self,
        backend: Any,
        heartbeat_interval: int,
        grace_period: int,
        stale_callback: StaleCallback | None = None,
    ) -> None:
        super().__init__(backend)
        self.heartbeat_interval = heartbeat_interval
        self.grace_period = grace_period
        self.stale_callback = stale_callback

    def record_heartbeat(self, trial_id: int) -> None:
        try:
            self.set_trial_system_attr(trial_id, HEARTBEAT_ATTR, time.time())
        except (optuna.exceptions.UpdateFinishedTrialError, KeyError):
            pass  # the trial has just finished (or another worker failed it as stale)

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        now = time.time()
        running = self.get_all_trials(study_id, deepcopy=False, states=(TrialState.RUNNING,))
        return [
            t._trial_id
            for t in running
            if isinstance(t.system_attrs.get(HEARTBEAT_ATTR), (int, float))
            and now - t.system_attrs[HEARTBEAT_ATTR] > self.grace_period
        ]

    def get_heartbeat_interval(self) -> int | None:
        return self.heartbeat_interval

    def get_heartbeat_stale_trial_callback(self) -> StaleCallback | None:
        return self.stale_callback

    def get_failed_trial_callback(self) -> StaleCallback | None:  # optuna < 4.9
        return self.stale_callback
