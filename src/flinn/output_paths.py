"""The one rule for every file a command writes (``--out``, ``--json``, ``--plots``).

A command never writes onto one of its own inputs, never onto a training run's files (its
checkpoints, config and logs are what ``--resume``, ``evaluate`` and ``export`` read; a new
file of another name beside them is fine), and never over a file that already exists unless
the user says ``--force``. The check runs before any work, so a refused command has changed
nothing.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path

from .errors import OutputPathError

__all__ = ["RUN_FILE_NAMES", "check_output_file", "check_output_folder", "is_run_folder"]

PathLike = str | os.PathLike

# What marks a folder as a training run's (see flinn.training.run_folder.RunFolder): its
# config with a log or a checkpoint, or the provenance and lock written before the first epoch.
_RUN_FILES = ("metrics.jsonl", "last.safetensors", "best.safetensors")
#: Every file name a run folder uses (RunFolder's paths; a test keeps the two in step).
RUN_FILE_NAMES = frozenset(
    {
        "config.toml",
        "metrics.jsonl",
        "best.safetensors",
        "last.safetensors",
        "summary.json",
        "source.json",
        "data.npz",
        "control-data.npz",
        "zero_input.npz",
        "init.safetensors",
        "prior.py",
        ".lock",
    }
)


def is_run_folder(folder: PathLike) -> bool:
    """Whether ``folder`` is a flinn training run folder (or one being started)."""
    root = Path(folder)
    if not root.is_dir():
        return False
    if (root / "config.toml").is_file() and any((root / f).exists() for f in _RUN_FILES):
        return True
    return (root / ".lock").exists() and (root / "source.json").exists()


def check_output_file(
    path: PathLike,
    option: str = "--out",
    *,
    inputs: Mapping[str, PathLike | None] | None = None,
    force: bool = False,
) -> Path:
    """``path`` when a command may write the file, else OutputPathError (one line).

    Args:
        path: the file the command will write.
        option: the option that named it, for the message (``--out``, ``--json``).
        inputs: what the command reads, by the name the message gives it (``{"--data": f}``);
            a run folder or a file. Writing onto one is refused even with ``force``.
        force: allow replacing an existing file that is none of the above.
    """
    target = Path(path)
    if target.is_dir():
        raise OutputPathError(f"{option} {path} is a folder: give the name of the file to write")
    for what, source in (inputs or {}).items():
        if source is not None and _same_file(target, Path(source)):
            raise OutputPathError(
                f"{option} {path} would overwrite {what} ({source}): choose another file"
            )
    _refuse_run_folder(target, option, path)
    if (target.exists() or target.is_symlink()) and not force:
        raise OutputPathError(
            f"{option} {path} already exists: choose another file, or give --force to replace it"
        )
    return target


def check_output_folder(
    path: PathLike, option: str, names: Iterable[str] = (), *, force: bool = False
) -> Path:
    """``path`` when a command may write the files ``names`` into that folder, else
    OutputPathError: the folder is not a file, not a run folder, and (without ``force``)
    holds none of ``names`` already."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise OutputPathError(f"{option} {path} is a file, not a folder")
    if is_run_folder(folder):
        raise OutputPathError(
            f"{option} {path} is a training run's folder: flinn never writes into one; "
            "choose another folder"
        )
    _refuse_run_folder(folder, option, path)
    existing = sorted(n for n in names if (folder / n).exists())
    if existing and not force:
        shown = ", ".join(existing[:3]) + (", ..." if len(existing) > 3 else "")
        raise OutputPathError(
            f"{option} {path} already holds {shown}: choose another folder, or give --force "
            "to replace them"
        )
    return folder


def _refuse_run_folder(target: Path, option: str, given: PathLike) -> None:
    """OutputPathError when ``target`` is a file of a training run's folder: one of the
    names a run uses, or any file already there."""
    folder = Path(os.path.abspath(target)).parent
    if not is_run_folder(folder):
        return
    if target.name in RUN_FILE_NAMES or target.exists() or target.is_symlink():
        raise OutputPathError(
            f"{option} {given} is a file of the training run {folder}: flinn never writes "
            "over a run's files; choose another file"
        )


def _same_file(target: Path, source: Path) -> bool:
    """Whether writing ``target`` would replace ``source`` (the same path, a link to it,
    or a file already in the input folder ``source``)."""
    if os.path.abspath(target) == os.path.abspath(source):
        return True
    if target.resolve() == source.resolve():
        return True
    try:
        if target.exists() and source.exists() and target.samefile(source):
            return True
    except OSError:
        return False
    return source.is_dir() and target.exists() and source.resolve() == target.resolve().parent
