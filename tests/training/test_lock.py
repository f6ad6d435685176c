"""The run-folder lock: a live holder in another process blocks, a dead one does not."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from flinn.errors import RunLockedError
from flinn.training.lock import LOCK_NAME, assert_unlocked, hold_run_lock, worker_slot

_HOLDER = """
import sys
from flinn.training.lock import hold_run_lock

with hold_run_lock(sys.argv[1]):
    print("locked", flush=True)
    sys.stdin.read()  # hold until the test closes our stdin (or kills us)
"""


@contextmanager
def lock_held_elsewhere(root: Path) -> Iterator[subprocess.Popen]:
    """Another process holding ``root``'s lock for the block."""
    with subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(root)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    ) as child:
        try:
            assert child.stdout is not None and child.stdout.readline().strip() == "locked"
            yield child
        finally:
            if child.poll() is None:
                child.kill()
            child.wait(timeout=60)


def test_another_live_process_holds_the_lock_and_a_killed_one_does_not(tmp_path: Path) -> None:
    with lock_held_elsewhere(tmp_path) as child:
        with pytest.raises(
            RunLockedError, match=f"in use by another flinn process \\(pid {child.pid}\\)"
        ):
            with hold_run_lock(tmp_path):
                pass
        with pytest.raises(RunLockedError, match=str(child.pid)):
            assert_unlocked(tmp_path)
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=60)
    # The killed holder's lock file stays, with its pid, and blocks nothing.
    assert (tmp_path / LOCK_NAME).read_text().strip() == str(child.pid)
    assert_unlocked(tmp_path)
    with hold_run_lock(tmp_path):
        assert (tmp_path / LOCK_NAME).read_text().strip() == str(os.getpid())
    assert (tmp_path / LOCK_NAME).read_text() == ""  # released


def test_holds_nest_within_one_process(tmp_path: Path) -> None:
    with hold_run_lock(tmp_path), hold_run_lock(tmp_path):
        assert_unlocked(tmp_path)  # our own lock is not someone else's
    with hold_run_lock(tmp_path):
        pass


def test_checking_a_folder_creates_nothing(tmp_path: Path) -> None:
    assert_unlocked(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_worker_numbers_are_distinct_while_held_and_free_again_after(tmp_path: Path) -> None:
    with worker_slot(tmp_path) as first, worker_slot(tmp_path) as second:
        assert (first, second) == (0, 1)
        with lock_held_elsewhere(tmp_path):  # the run lock is another file
            with worker_slot(tmp_path) as third:
                assert third == 2
    with worker_slot(tmp_path) as again:
        assert again == 0
