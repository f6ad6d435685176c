"""Load a trained model: the best or last checkpoint of a run folder, or a checkpoint file."""

from __future__ import annotations

from pathlib import Path

from ..errors import CheckpointError
from .checkpoint import Checkpoint, load_checkpoint
from .run_folder import RunFolder

__all__ = ["checkpoint_path", "load_run"]


def checkpoint_path(path: str | Path, which: str = "best") -> Path:
    """The checkpoint file of a run folder (``which``: best/last), or ``path`` itself."""
    path = Path(path)
    if which not in ("best", "last"):
        raise CheckpointError(f"which must be 'best' or 'last', got {which!r}")
    if path.is_dir():
        folder = RunFolder(path)
        chosen = folder.best if which == "best" else folder.last
        if not chosen.is_file():
            raise CheckpointError(f"{path} is not a flinn run folder (no {chosen.name})")
        return chosen
    return path


def load_run(path: str | Path, device: str = "cpu", which: str = "best") -> Checkpoint:
    """The checkpoint (model + metadata) of a run folder (``which``: best/last) or file."""
    return load_checkpoint(checkpoint_path(path, which), device=device)
