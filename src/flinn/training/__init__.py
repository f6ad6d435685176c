"""Training: configuration, window sampling, the training loop, checkpoints, run folders, runs."""

from .checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from .config import TrainConfig, load_config, save_config
from .loading import load_run
from .run import resume_run, start_run
from .run_folder import RunFolder, new_run_path
from .trainer import TrainingResult, dataset_fingerprint, train
from .windows import WindowSampler
from .zero_input import simulate_zero_input

__all__ = [
    "Checkpoint",
    "RunFolder",
    "TrainConfig",
    "TrainingResult",
    "WindowSampler",
    "dataset_fingerprint",
    "load_checkpoint",
    "load_config",
    "load_run",
    "new_run_path",
    "resume_run",
    "save_checkpoint",
    "save_config",
    "simulate_zero_input",
    "start_run",
    "train",
]
