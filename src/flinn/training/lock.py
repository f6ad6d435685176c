"""An advisory lock on a run folder, so that two processes never write one run at once.

The lock is ``fcntl.flock`` on a small file in the folder, held for the whole run. The
kernel releases a flock when its process dies, however it dies, so a lock file left behind
by a killed run blocks nothing: only a live holder does. The file records the holder's pid
for the message a second writer gets.
"""

from __future__ import annotations

import errno
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import RunFolderError, RunLockedError

try:  # POSIX; elsewhere runs are not locked
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

__all__ = ["LOCK_NAME", "assert_unlocked", "hold_run_lock", "worker_slot"]

#: The lock file's name inside a run folder.
LOCK_NAME = ".lock"

# Locks this process holds: realpath -> [fd or None, depth]. A flock belongs to an open file
# description, so a second open() + flock() in the same process would block itself; nested
# holds (the CLI's run and the fit inside it) share one.
_held: dict[str, list] = {}
_registry = threading.Lock()


@contextmanager
def hold_run_lock(root: str | Path) -> Iterator[None]:
    """Hold the lock of the run folder ``root`` (an existing directory) for the block.

    Raises:
        RunLockedError: another live process holds it (the message names its pid).
        RunFolderError: the lock file cannot be created (e.g. a read-only folder).
    """
    key = f"{os.getpid()}:{os.path.realpath(root)}"  # a forked child holds nothing
    with _registry:
        entry = _held.get(key)
        if entry is None:
            _held[key] = entry = [_acquire(Path(root)), 0]
        entry[1] += 1
    try:
        yield
    finally:
        with _registry:
            entry[1] -= 1
            if entry[1] == 0:
                del _held[key]
                _release(entry[0])


def assert_unlocked(root: str | Path) -> None:
    """Raise RunLockedError if another live process holds ``root``'s lock (creates nothing)."""
    path = Path(root) / LOCK_NAME
    if fcntl is None or f"{os.getpid()}:{os.path.realpath(root)}" in _held:
        return
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # no lock file: no run ever started here
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        raise _locked(Path(root), _read_pid(fd)) from None
    except OSError:
        pass
    finally:
        os.close(fd)  # also drops the shared lock just taken


def _locked(root: Path, holder: int | None) -> RunLockedError:
    who = f"another flinn process (pid {holder})" if holder else "another flinn process"
    return RunLockedError(
        f"{root} is in use by {who}: wait for it to finish, or train into another --out"
    )


@contextmanager
def worker_slot(root: str | Path, limit: int = 1024) -> Iterator[int]:
    """The lowest worker number ``k`` whose lock ``root/.worker-k.lock`` no live process
    holds, held for the block: processes that share ``root`` each get their own number.

    Raises:
        RunLockedError: all ``limit`` numbers are taken.
    """
    root = Path(root)
    for k in range(limit):
        try:
            fd = _acquire(root, f".worker-{k}.lock")
        except RunLockedError:
            continue
        try:
            yield k
        finally:
            _release(fd)
        return
    raise RunLockedError(f"{root}: all {limit} worker numbers are in use")


def _acquire(root: Path, name: str = LOCK_NAME) -> int | None:
    path = root / name
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise RunFolderError(f"cannot create the lock file {path}: {exc.strerror}") from None
    if fcntl is None:  # pragma: no cover
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _read_pid(fd)
        os.close(fd)
        raise _locked(root, holder) from None
    except OSError as exc:
        if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
            os.close(fd)
            raise
        # A file system without flock (some network mounts): run unlocked rather than not at all.
        return fd
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def _release(fd: int | None) -> None:
    if fd is None:  # pragma: no cover
        return
    try:
        os.ftruncate(fd, 0)  # a lock file a finished run leaves names nobody
    except OSError:
        pass
    # Closing the descriptor releases the flock. The file stays: unlinking it would let a
    # process that opened it just before lock an orphaned inode while a third locks a new one.
    os.close(fd)


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None
