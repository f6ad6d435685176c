"""The Python front door: fit a model to a dataset, load a trained one."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from .data import Dataset
from .feedback import ControllableFLNet
from .training import TrainConfig, load_run, train

__all__ = ["fit", "load", "load_run"]


def fit(
    dataset: Dataset,
    config: TrainConfig | None = None,
    run_dir: str | Path | None = None,
    prior: str | None = None,
    **options: Any,
) -> ControllableFLNet:
    """Learn a feedback linearization from ``dataset``; returns the best model (with
    ``model.controller(...)``).

    ``prior``: as ``flinn train --prior``, ``"nominal"`` (the data's built-in system's
    uncertain model) or ``"path/to/file.py:NAME"`` (a ``FunctionSystem``): the learned maps
    then correct that model's feedback linearization (``config.model.prior`` says the same).

    ``options`` go to :func:`flinn.training.train` (``device``, ``progress``, ``zero_input``...),
    which returns the whole :class:`~flinn.training.TrainingResult` (history, run folder).

    Example:
        >>> model = flinn.fit(dataset, TrainConfig(epochs=50))      # doctest: +SKIP
        >>> x_hat = model.predict(x_windows, u_windows)            # doctest: +SKIP
    """
    if prior is not None:
        config = config if config is not None else TrainConfig()
        config = config.replace(model=dataclasses.replace(config.model, prior=prior))
    return train(dataset, config, run_dir, **options).model


def load(path: str | Path, device: str = "cpu") -> ControllableFLNet:
    """The best model of a run folder, or the model in a ``.safetensors`` checkpoint, in
    eval mode: ready to predict and control. :func:`load_run` gives the whole checkpoint
    (the model with its training metadata, ``which="last"`` for the last one)."""
    model = load_run(path, device).model
    model.eval()
    return model
