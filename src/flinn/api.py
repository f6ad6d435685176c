"""The Python front door: fit a model to a dataset, load a trained one."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from .data import Dataset
from .errors import ConfigError
from .feedback import ControllableFLNet
from .training import TrainConfig, load_run, train
from .training.prior import SINDYC, fitted_prior
from .training.problem import check_training_data
from .training.run_folder import RunFolder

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
    uncertain model), ``"sindyc"`` (SINDYc's model of the training split, saved as
    ``run_dir/prior.py``; needs ``run_dir`` and ``flinn[peers]``) or
    ``"path/to/file.py:NAME"`` (a ``FunctionSystem``): the learned maps then correct that
    model's feedback linearization (``config.model.prior`` says the same).

    ``options`` go to :func:`flinn.training.train` (``device``, ``progress``, ``zero_input``...),
    which returns the whole :class:`~flinn.training.TrainingResult` (history, run folder).

    Example:
        >>> model = flinn.fit(dataset, TrainConfig(epochs=50))      # doctest: +SKIP
        >>> x_hat = model.predict(x_windows, u_windows)            # doctest: +SKIP
    """
    if prior is not None:
        config = config if config is not None else TrainConfig()
        config = config.replace(model=dataclasses.replace(config.model, prior=prior))
    if config is not None and config.model.prior == SINDYC:
        config = _fitted_sindyc(dataset, config, run_dir)
    return train(dataset, config, run_dir, **options).model


def _fitted_sindyc(
    dataset: Dataset, config: TrainConfig, run_dir: str | Path | None
) -> TrainConfig:
    """``config`` with ``prior="sindyc"`` fitted to ``dataset``'s training split and saved as
    ``run_dir/prior.py`` (ConfigError without a run folder to keep it in)."""
    from .evaluation.peers.sindyc_prior import sindyc_prior

    if run_dir is None:
        raise ConfigError(
            "prior='sindyc' saves its fit as prior.py in the run folder: give run_dir"
        )
    folder = RunFolder(Path(run_dir))
    folder.check_new()
    train_split, _ = check_training_data(dataset, config)
    config, text = fitted_prior(config, train_split, folder.prior, sindyc_prior)
    with folder.writing(folder.prior):
        folder.root.mkdir(parents=True, exist_ok=True)
        folder.prior.write_bytes(text.encode())
    return config


def load(path: str | Path, device: str = "cpu") -> ControllableFLNet:
    """The best model of a run folder, or the model in a ``.safetensors`` checkpoint, in
    eval mode: ready to predict and control. :func:`load_run` gives the whole checkpoint
    (the model with its training metadata, ``which="last"`` for the last one)."""
    model = load_run(path, device).model
    model.eval()
    return model
