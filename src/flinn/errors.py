"""The exceptions flinn raises for a user's mistake (bad data, bad config, bad files).

Every class derives from :class:`FlinnError`, which the CLI prints as one line (exit 2).
Classes that replace a former ``ValueError`` still derive from ``ValueError`` so that
callers' ``except ValueError`` keeps working.
"""

from __future__ import annotations

__all__ = [
    "ArgumentError",
    "CheckpointError",
    "ConfigError",
    "ControlError",
    "DataError",
    "FlinnError",
    "OutputPathError",
    "PlantError",
    "RunFolderError",
    "RunLockedError",
    "SimulationDiverged",
    "StudyError",
    "TrainingDiverged",
]


class FlinnError(Exception):
    """A problem with what the user gave flinn; the CLI prints it as one line."""


class ArgumentError(FlinnError, ValueError):
    """An argument to a library function is out of its range (a count, a period, a width...)."""


class DataError(FlinnError, ValueError):
    """A dataset (array, .npz or .csv) is malformed: shape, finiteness, sampling period..."""


class ConfigError(FlinnError, ValueError):
    """A training configuration (TOML file or options) has a bad field, type or value."""


class CheckpointError(FlinnError):
    """A checkpoint file is missing, corrupt, not flinn's, or for another model shape."""


class RunFolderError(FlinnError):
    """A run folder cannot be used: not a flinn run, would overwrite a user's files..."""


class OutputPathError(FlinnError):
    """A command's output file or folder would overwrite an input, a run or a user's file."""


class RunLockedError(RunFolderError):
    """Another live process holds the run folder's lock."""


class SimulationDiverged(FlinnError, FloatingPointError):
    """A simulated trajectory became NaN or inf (an input, a noise or a start too large)."""


class ControlError(FlinnError, ValueError):
    """A controller cannot be designed or run as asked (poles, gain shape, sampling period)."""


class PlantError(FlinnError, ValueError):
    """A plant cannot be built or run as asked: a bad ``--plant`` spec, a file that does not
    load, an environment without a state map, a sampling period that is not the model's."""


class TrainingDiverged(FlinnError):
    """The loss became NaN or inf and could not be recovered, or nothing was learned."""


class StudyError(FlinnError):
    """A study of ``flinn reproduce`` failed; the others' results are kept in the report."""
