"""The exceptions flinn raises for a user's mistake (bad data, bad config, bad files)."""

from __future__ import annotations

__all__ = ["CheckpointError", "DataError", "FlinnError", "TrainingDiverged"]


class FlinnError(Exception):
    """A problem with what the user gave flinn; the CLI prints it as one line."""


class DataError(FlinnError, ValueError):
    """A dataset (array, .npz or .csv) is malformed: shape, finiteness, sampling period..."""


class CheckpointError(FlinnError):
    """A checkpoint file is missing, corrupt, not flinn's, or for another model shape."""


class TrainingDiverged(FlinnError):
    """The loss became NaN or inf and could not be recovered."""
