"""Load a trained model: the best or last checkpoint of a run folder, or a checkpoint file."""

from __future__ import annotations

from pathlib import Path

from ..errors import CheckpointError, RunFolderError
from .checkpoint import Checkpoint, load_checkpoint
from .run_folder import CONTROL_FOLDER, CONTROL_RECORD, RunFolder

__all__ = ["CONTROL_ROLE", "checkpoint_path", "control_checkpoint", "load_run"]

#: The ``init_model`` that ``source.json`` records for a fine-tune of a control model.
CONTROL_ROLE = "control"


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
    """The checkpoint (model + metadata) of a run folder (``which``: best/last) or file.

    A run folder that holds a control checkpoint (:func:`control_checkpoint`: the one
    ``flinn train`` wrote after the predictor, or the last of a fine-tuned control model)
    gives the predictor, carrying the control model as ``model.control_model``: its
    controllers run on that one."""
    checkpoint = load_checkpoint(checkpoint_path(path, which), device=device)
    control = control_checkpoint(path)
    if control is not None:
        model = load_checkpoint(control, device=device).model
        model.eval()
        checkpoint.model.use_control_model(model)
    return checkpoint


def control_checkpoint(path: str | Path) -> Path | None:
    """The control checkpoint of the run folder ``path``: the one ``control/control.json``
    names, or, in a run that fine-tuned a control model (``flinn train --init``), its last
    checkpoint, as a round's; None where there is none, or ``path`` is a checkpoint file. A
    record that names a file outside ``control/`` or one that is missing is refused
    (CheckpointError)."""
    folder = Path(path) / CONTROL_FOLDER
    record = folder / CONTROL_RECORD
    if not Path(path).is_dir():
        return None
    if not record.is_file():
        return _fine_tuned_control(RunFolder(Path(path)))
    try:
        name = RunFolder(folder).read_json(record)["checkpoint"]
    except (RunFolderError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{record}: not a control record ({exc})") from None
    chosen = (folder / str(name)).resolve()
    if folder.resolve() not in chosen.parents or not chosen.is_file():
        raise CheckpointError(f"{record} names {name!r}: not a checkpoint inside {folder}")
    return chosen


def _fine_tuned_control(run: RunFolder) -> Path | None:
    """The last checkpoint of ``run`` where its ``source.json`` says it fine-tuned a control
    model (a round does not lower the open-loop validation error, so its best checkpoint
    would be about the model it started from)."""
    try:
        role = run.read_source().get("init_model") if run.source.is_file() else None
    except RunFolderError:
        return None  # a damaged record: the run's own checkpoints, as before it
    return run.last.resolve() if role == CONTROL_ROLE and run.last.is_file() else None
