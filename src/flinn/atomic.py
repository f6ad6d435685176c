"""Atomic file writes: a temporary file in the same folder, then an atomic rename."""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write", "atomic_write_text", "remove_orphan_temporaries", "temporary_files"]

# mkstemp names: prefix, 8 characters from "a-z0-9_", suffix (see ``atomic_write``).
_TEMPORARY = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` then rename onto ``path``, so readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        # mkstemp creates 0600 files; give the result the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def temporary_files(folder: str | Path) -> list[Path]:
    """The temporary files of :func:`atomic_write` in ``folder`` (sorted; none if absent)."""
    try:
        entries = list(os.scandir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return []
    return sorted(
        Path(e.path)
        for e in entries
        if _TEMPORARY.match(e.name) and e.is_file(follow_symlinks=False)
    )


def remove_orphan_temporaries(folder: str | Path) -> list[Path]:
    """Delete the temporary files that :func:`atomic_write` left in ``folder`` when its
    process was killed (SIGKILL skips the clean-up); returns the paths removed.

    Only call this while no other process can be writing into ``folder`` (for a run folder:
    while holding its lock), or a write in progress would lose its temporary file.
    """
    removed = temporary_files(folder)
    for path in removed:
        path.unlink(missing_ok=True)
    return removed
