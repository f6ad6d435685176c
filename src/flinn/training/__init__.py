"""Training: configuration, window sampling, the training loop, checkpoints, run folders."""

from .checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from .config import TrainConfig, load_config, save_config
from .loading import load_run
from .run_folder import RunFolder, new_run_path
from .trainer import FitResult, dataset_fingerprint, fit
from .windows import WindowSampler

__all__ = [
    "Checkpoint",
    "FitResult",
    "RunFolder",
    "TrainConfig",
    "WindowSampler",
    "dataset_fingerprint",
    "fit",
    "load_checkpoint",
    "load_config",
    "load_run",
    "new_run_path",
    "save_checkpoint",
    "save_config",
]
