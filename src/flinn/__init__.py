"""flinn: learn feedback linearizations of unknown control-affine systems from data."""

from ._version import __version__
from .api import fit, load, load_run  # noqa: E402
from .data import Dataset  # noqa: E402
from .errors import CheckpointError, DataError, FlinnError, TrainingDiverged  # noqa: E402
from .evaluation.evaluate import evaluate_model  # noqa: E402
from .feedback import ControllableFLNet as FLNet  # noqa: E402  (the network, with .controller)
from .feedback import LinearizingController  # noqa: E402
from .generation import simulate_dataset  # noqa: E402
from .models import ModelConfig  # noqa: E402
from .systems import (  # noqa: E402
    C1,
    C2,
    C3,
    ControlAffineSystem,
    FunctionSystem,
    get_system,
    register_system,
)
from .training import TrainConfig  # noqa: E402

__all__ = [
    "C1",
    "C2",
    "C3",
    "CheckpointError",
    "ControlAffineSystem",
    "DataError",
    "Dataset",
    "FLNet",
    "FlinnError",
    "FunctionSystem",
    "LinearizingController",
    "ModelConfig",
    "TrainConfig",
    "TrainingDiverged",
    "__version__",
    "evaluate_model",
    "fit",
    "get_system",
    "load",
    "load_run",
    "register_system",
    "simulate_dataset",
]
