"""The model ``flinn train --init`` fine-tunes, and what that model was trained on.

A run folder that holds a control model (``control/control.json``) gives that one: its
controller is the one the new logs came from, and the one the fine-tuned run must drive.
The fine-tune then goes on as one more identification round: on the run's data plus the
last round's logs (the data the checkpoint's fingerprint names), with the round's own
configuration (its one-step weight, epochs and learning rate). So does a run that
fine-tuned a control model, with its last checkpoint and its own configuration
(:func:`~flinn.training.loading.control_checkpoint`). Any other run folder gives its best
checkpoint and its own configuration; a checkpoint file gives itself alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .loading import CONTROL_ROLE, checkpoint_path, control_checkpoint
from .run_folder import CONTROL_FOLDER, RunFolder

__all__ = ["InitialModel", "initial_model"]


@dataclass(frozen=True)
class InitialModel:
    """The model a fine-tune starts from.

    Attributes:
        checkpoint: the checkpoint file.
        data: the data files it was trained on, in the order it saw them (their
            concatenation is what its ``data_fingerprint`` names); empty where not known.
        config: the configuration file it was trained with, the fine-tune's base (None:
            not known, so the recipe is the base).
        role: ``"control"`` (a run's control model, or a fine-tune of one), ``"predictor"``
            (a run's best checkpoint) or ``"file"`` (a checkpoint file given as such).
    """

    checkpoint: Path
    data: tuple[Path, ...]
    config: Path | None
    role: str

    def describe(self, given: str | Path) -> str:
        """One line for the log: which model of ``given`` is fine-tuned."""
        if self.role == "file":
            return f"fine-tuning the checkpoint {self.checkpoint}"
        inside = Path(*self.checkpoint.parts[-3:])  # control/round2/last.safetensors
        if self.role == CONTROL_ROLE and inside.parts[0] == CONTROL_FOLDER:
            return (
                f"fine-tuning the control model of {given} ({inside}, the one its controllers "
                f"use; --init {Path(given) / 'best.safetensors'} fine-tunes the predictor)"
            )
        return f"fine-tuning {given} ({self.checkpoint.name})"


def initial_model(path: str | Path) -> InitialModel:
    """The model that ``--init path`` fine-tunes: a run folder's control model where it has
    one (or, in a fine-tune of one, its last checkpoint), else its best checkpoint; a
    checkpoint file itself. Raises CheckpointError where a
    run folder holds no checkpoint or a hostile control record."""
    path = Path(path)
    if not path.is_dir():
        return InitialModel(path, (), None, "file")
    folder = RunFolder(path)
    control = control_checkpoint(path)
    if control is None:
        own = folder.training_data()
        config = folder.config if folder.config.is_file() else None
        return InitialModel(
            checkpoint_path(path), () if own is None else (own,), config, "predictor"
        )
    own = folder.control_training_data()  # the data the control model was trained on
    data: tuple[Path, ...] = () if own is None else (own,)
    if control.parent.parent == (path / CONTROL_FOLDER).resolve():  # a round of control/
        logs = control.parent.with_name(f"{control.parent.name}-logs.npz")
        data = data + (logs,) if data and logs.is_file() else data
    config = control.parent / folder.config.name
    return InitialModel(control, data, config if config.is_file() else None, CONTROL_ROLE)
