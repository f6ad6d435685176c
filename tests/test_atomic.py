"""Atomic writes: all or nothing, and what a killed writer leaves behind is found and removed."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

import flinn.atomic
from flinn.atomic import (
    atomic_write,
    atomic_write_text,
    remove_orphan_temporaries,
    temporary_files,
)

# A writer SIGKILLed halfway through (flinn.atomic loaded alone: no torch to import).
_KILLED_WRITER = """
import importlib.util, os, signal, sys
spec = importlib.util.spec_from_file_location("atomic", sys.argv[1])
atomic = importlib.util.module_from_spec(spec)
spec.loader.exec_module(atomic)

def die(tmp):
    tmp.write_bytes(b"half")
    os.kill(os.getpid(), signal.SIGKILL)

atomic.atomic_write(sys.argv[2], die)
"""


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "a.txt"
    atomic_write_text(path, "old")

    def fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space left"):
        atomic_write(path, fail)
    assert path.read_text() == "old" and temporary_files(tmp_path) == []


def test_a_killed_writer_leaves_a_temporary_that_is_removed_later(tmp_path: Path) -> None:
    path = tmp_path / "last.safetensors"
    atomic_write_text(path, "good")
    killed = subprocess.run(
        [sys.executable, "-c", _KILLED_WRITER, flinn.atomic.__file__, str(path)]
    )
    assert killed.returncode == -signal.SIGKILL
    orphans = temporary_files(tmp_path)
    assert [p.name.startswith(".last.safetensors.") for p in orphans] == [True]
    (tmp_path / ".hidden").write_text("mine")
    (tmp_path / "notes.tmp").write_text("mine too")
    assert remove_orphan_temporaries(tmp_path) == orphans
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        ".hidden",
        "last.safetensors",
        "notes.tmp",
    ]
    assert path.read_text() == "good"
    assert remove_orphan_temporaries(tmp_path / "absent") == []
