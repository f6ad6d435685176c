"""What a training run learns from, fixed from its first step to its last.

:func:`prepare` checks the data and builds everything a run needs before it touches the
disk: the train/validation split, the initial model with its normalisers, the window
samplers, the validation batch, ``eps3`` and the L1 weights.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..data import Dataset
from ..errors import ConfigError, DataError
from ..feedback import ControllableFLNet
from ..losses import eps3_from_inputs, increment_scale
from ..models import FLNet, ModelConfig, default_indices
from ..runtime import resolve_device
from .config import TrainConfig
from .outputs import choose_outputs
from .prior import prior_maps, with_prior
from .windows import WindowSampler

__all__ = [
    "Problem",
    "check_training_data",
    "dataset_fingerprint",
    "paper_state_weights",
    "prepare",
    "validation_error",
]


@dataclass(frozen=True)
class Problem:
    """The data side of a run (immutable; the model and optimizer live in the state).

    Attributes:
        config: the training configuration.
        dataset: all trajectories; ``train_set`` and ``val_set`` are its split.
        sampler: training windows; ``zero_sampler``: stage 1's zero-input windows (or None).
        x_val, u_val: the validation batch, ``(N_val, H+1, n)`` and ``(N_val, H+1)``
            (``(N_val, H+1, m)`` for m inputs).
        eps3: L3's bound on ``|v|``.
        weights: L1's per-state weights ``(n,)``, float64.
        step_scale: L5's mean squared increment rate per state ``(n,)``, float64.
        step_weights: L5's per-state weights ``(n,)`` (L1's before normalisation), float64.
        fingerprint: :func:`dataset_fingerprint` of ``dataset``.
        device: where training runs.
    """

    config: TrainConfig
    dataset: Dataset
    train_set: Dataset
    val_set: Dataset
    sampler: WindowSampler
    zero_sampler: WindowSampler | None
    x_val: Tensor
    u_val: Tensor
    eps3: float
    weights: Tensor
    step_scale: Tensor
    step_weights: Tensor
    fingerprint: str
    device: torch.device


def dataset_fingerprint(dataset: Dataset) -> str:
    """SHA-256 of a dataset's arrays and sampling period (to check a resume uses the same data)."""
    h = hashlib.sha256()
    h.update(np.float64(dataset.dt).tobytes())
    for traj in dataset:
        h.update(np.ascontiguousarray(traj.x).tobytes())
        h.update(np.ascontiguousarray(traj.u).tobytes())
    return h.hexdigest()


def paper_state_weights(system: object) -> tuple[float, ...] | None:
    """The L1 state weights of a built-in system's paper setup (None for other systems)."""
    paper = getattr(system, "paper", None)
    return paper.state_weights if paper is not None else None


def check_training_data(
    dataset: Dataset, config: TrainConfig, zero_input: Dataset | None = None
) -> tuple[Dataset, Dataset]:
    """Raise DataError (or ConfigError) for data a run cannot learn from; return the
    (train, validation) split.

    Cheap, and run before any run folder is created, so a rejected dataset leaves nothing
    behind. The training inputs must vary: with a constant ``u`` nothing shows how the input
    acts on the state. Stage 1 of the two-stage strategy uses zero-input data on purpose;
    that set is only checked for shape and sampling period.
    """
    if dataset.num_trajectories < 2:
        raise DataError("training needs at least 2 trajectories (one is held out for validation)")
    if config.strategy == "two-stage":
        if zero_input is None:
            raise ConfigError(
                "the two-stage strategy needs zero-input trajectories (Remark 3): pass "
                "zero_input data, or train with --system so flinn can simulate them"
            )
        zero_input.check_compatible(n=dataset.n, dt=dataset.dt)
    model_config(dataset, config, infer=False)  # the data's inputs must fit the [model] table
    train_set, val_set = dataset.split(config.validation_fraction, config.seed)
    u = np.concatenate([t.u for t in train_set])
    if dataset.m == 1:
        spread, level = float(u.max() - u.min()), float(np.abs(u).max())
        if not spread > 1e-9 * (1.0 + level):
            raise DataError(
                f"the training input u is constant ({float(u[0]):g} in every sample), so it "
                "does not excite the system and how u acts on the state cannot be learned: "
                "record data under a varying input"
            )
        return train_set, val_set
    # Several inputs: each must vary on its own, or its column of B cannot be learned.
    for j in range(dataset.m):
        uj = u[:, j]
        spread, level = float(uj.max() - uj.min()), float(np.abs(uj).max())
        if not spread > 1e-9 * (1.0 + level):
            raise DataError(
                f"the training input u{j + 1} is constant ({float(uj[0]):g} in every sample), "
                f"so how u{j + 1} acts on the state cannot be learned: record data under "
                "varying inputs"
            )
    return train_set, val_set


def with_data_inputs(dataset: Dataset, config: TrainConfig, infer: bool = True) -> TrainConfig:
    """``config`` with its model's input count and outputs set from the data: unchanged for
    one input without ``outputs`` (so single-input configurations are exactly as given),
    ``inputs = dataset.m`` and the chosen ``outputs`` else (see :func:`model_config`)."""
    model = model_config(dataset, config, infer)
    return config if model is config.model else dataclasses.replace(config, model=model)


def model_config(dataset: Dataset, config: TrainConfig, infer: bool = True) -> ModelConfig:
    """The [model] table for ``dataset``'s inputs; ConfigError where it names another count.

    The outputs are :func:`~flinn.training.outputs.choose_outputs`': the config's
    ``outputs`` (names or indices), the table's own, a built-in system's ``output_states``
    when the data name one, else (if ``infer``) those inferred from the data, where a
    choice the data do not decide is a ConfigError that says what to pass. Where the
    inferred chains have other lengths than the table's default indices, they become its
    ``indices``.
    """
    given = config.model
    if dataset.m == 1 and given.inputs == 1 and config.outputs is None:
        return given
    if given.inputs not in (1, dataset.m):
        raise ConfigError(
            f"the config's [model] has inputs = {given.inputs}, but the data have "
            f"{dataset.m} input(s)"
        )
    changes: dict[str, object] = {}
    if given.inputs != dataset.m:
        changes["inputs"] = dataset.m
    choice = choose_outputs(dataset, config.outputs, given.outputs, infer)
    if choice is not None and choice.outputs != given.outputs:
        changes["outputs"] = choice.outputs
    if choice is not None and choice.chains is not None and given.indices is None:
        lengths = tuple(len(c) for c in choice.chains)
        if lengths != default_indices(dataset.n, dataset.m):
            changes["indices"] = lengths
    return dataclasses.replace(given, **changes) if changes else given


def prepare(
    dataset: Dataset,
    config: TrainConfig,
    zero_input: Dataset | None = None,
    default_state_weights: tuple[float, ...] | None = None,
    device: str = "auto",
    init: FLNet | None = None,
    infer_outputs: bool = True,
) -> tuple[Problem, FLNet]:
    """The run's :class:`Problem` and its initial model: weights from ``config.seed``, or a
    copy of ``init`` (fine-tuning) that keeps its normalisers and widens its domain.

    ``infer_outputs``: infer a multi-input model's outputs from the data where nothing
    names them (False on resume, and with ``init``, which keep their own)."""
    train_set, val_set = check_training_data(dataset, config, zero_input)
    config = with_data_inputs(dataset, config, infer=infer_outputs and init is None)
    config = with_prior(config, dataset.system or None)
    dev = resolve_device(device)
    dtype = config.model.torch_dtype
    flat_x = torch.as_tensor(np.concatenate([t.x for t in train_set]))
    flat_u = torch.as_tensor(np.concatenate([t.u for t in train_set]))
    if init is not None:
        model = _fine_tuned(init, dataset, config).widen_domain(flat_x, flat_u)
    else:
        # Initial weights from the seed, without touching the caller's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            maps = None if config.model.prior is None else prior_maps(config.model.prior, flat_x)
            model = ControllableFLNet(dataset.n, dataset.dt, config.model, prior=maps)
        model.from_data_statistics(flat_x, flat_u)
    model.to(dev)
    eps3 = config.eps3 or eps3_from_inputs(model, flat_u)
    x_val, u_val = _validation_windows(val_set, config.validation_horizon, dtype, dev)
    problem = Problem(
        config=config,
        dataset=dataset,
        train_set=train_set,
        val_set=val_set,
        sampler=WindowSampler(train_set, dtype=dtype, device=dev),
        zero_sampler=WindowSampler(zero_input, dtype=dtype, device=dev) if zero_input else None,
        x_val=x_val,
        u_val=u_val,
        eps3=eps3,
        weights=_state_weights(config, model, default_state_weights),
        step_scale=_increment_scale(train_set),
        step_weights=_state_weights(config, model, default_state_weights, normalize=False),
        fingerprint=dataset_fingerprint(dataset),
        device=dev,
    )
    return problem, model


def _fine_tuned(init: FLNet, dataset: Dataset, config: TrainConfig) -> FLNet:
    """A copy of ``init`` to train on, after checking it fits the data and the config."""
    if (init.n, init.dt) != (dataset.n, dataset.dt):
        raise DataError(
            f"the initial model has n = {init.n} states at dt = {init.dt:g} s, but the data "
            f"have n = {dataset.n} at dt = {dataset.dt:g} s"
        )
    if init.config.outputs != config.model.outputs and init.config == dataclasses.replace(
        config.model, outputs=init.config.outputs
    ):
        init = init.with_outputs(config.model.outputs)  # --outputs on a fine-tuning run
    if init.config != config.model:
        raise ConfigError(
            "the config's [model] table differs from the initial model's architecture: "
            "fine-tuning keeps the architecture (drop [model] from the config)"
        )
    if isinstance(init, ControllableFLNet):
        return copy.deepcopy(init).cpu()
    # A bare network (built by hand): the same weights in the model flinn hands out.
    tuned = ControllableFLNet(init.n, init.dt, init.config, prior=init.prior_maps)
    tuned.load_state_dict(init.state_dict())
    return tuned.to(next(init.parameters()).dtype)


def validation_error(model: FLNet, x: Tensor, u: Tensor, chunk: int = 64) -> float:
    """Mean over trajectories, steps and states of |x_hat - x| / std_x (scale-free);
    inf when a prediction is not finite."""
    total, count = 0.0, 0
    with torch.no_grad():
        for start in range(0, x.shape[0], chunk):
            xb, ub = x[start : start + chunk], u[start : start + chunk]
            err = (model.predict(xb, ub) - xb[:, 1:]).abs() / model.x_norm.std
            if not torch.isfinite(err).all():
                return math.inf
            total += float(err.sum())
            count += err.numel()
    return total / count


def _validation_windows(
    dataset: Dataset, horizon: float | None, dtype: torch.dtype, device: torch.device
) -> tuple[Tensor, Tensor]:
    """Open-loop validation batch: the first H+1 samples of every validation trajectory."""
    steps = int(dataset.lengths.min()) - 1
    if horizon is not None:
        steps = min(steps, max(1, int(round(horizon / dataset.dt))))
    x = np.stack([t.x[: steps + 1] for t in dataset])
    u = np.stack([t.u[: steps + 1] for t in dataset])
    return (
        torch.as_tensor(x, dtype=dtype, device=device),
        torch.as_tensor(u, dtype=dtype, device=device),
    )


def _increment_scale(dataset: Dataset) -> Tensor:
    """L5's ``s^2``: the mean squared increment rate per state over every trajectory."""
    moving = [t.x for t in dataset if len(t.x) > 1]
    sums = sum(increment_scale(torch.tensor(x), dataset.dt) * (len(x) - 1) for x in moving)
    scale = sums / float(sum(len(x) - 1 for x in moving))
    # A state that never moves in the data would divide by 0 wherever its rate is 0.
    return torch.clamp(scale, min=1e-12 * float(scale.max()) + 1e-300)


def _state_weights(
    config: TrainConfig,
    model: FLNet,
    default: tuple[float, ...] | None,
    normalize: bool = True,
) -> Tensor:
    weights = config.state_weights if config.state_weights is not None else default
    w = torch.ones(model.n) if weights is None else torch.tensor(weights, dtype=torch.float64)
    if w.shape != (model.n,):
        raise ConfigError(f"state_weights must have {model.n} entries, got {len(w)}")
    w = w.double()
    if normalize and config.normalize_loss:
        w = w / model.x_norm.std.detach().cpu().double() ** 2
    return w
