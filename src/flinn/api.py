"""The Python front door: fit a model to a dataset, load a trained one."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .data import Dataset
from .models import FLNet
from .training import TrainConfig, load_run
from .training import fit as _fit

__all__ = ["fit", "load", "load_run"]


def fit(
    dataset: Dataset,
    config: TrainConfig | None = None,
    run_dir: str | Path | None = None,
    **options: Any,
) -> FLNet:
    """Learn a feedback linearization from ``dataset``; returns the best model.

    ``options`` go to :func:`flinn.training.fit` (``device``, ``progress``, ``zero_input``...).

    Example:
        >>> model = flinn.fit(dataset, TrainConfig(epochs=50))      # doctest: +SKIP
        >>> x_hat = model.predict(x_windows, u_windows)            # doctest: +SKIP
    """
    return _fit(dataset, config, run_dir, **options).model


def load(path: str | Path, device: str = "cpu") -> FLNet:
    """The best model of a run folder, or the model in a ``.safetensors`` checkpoint."""
    model = load_run(path, device).model
    model.eval()
    return model
