"""The nominal-model prior of a training run: what ``--prior`` names, and its maps.

A prior is a control-affine model the engineer already has; the learned maps start from its
analytic feedback linearization (:class:`~flinn.analytic.AnalyticLinearization`) and learn
corrections (:class:`~flinn.models.FLNet` with ``config.prior``). What the user gives and
what is recorded in the model's config (and so in every checkpoint):

* ``nominal`` -> ``nominal:<system>``: a built-in system's ``uncertain()`` model, the one
  the analytic baseline uses (``flinn evaluate``'s ``analytic`` row);
* ``path/to/file.py:NAME`` -> ``file:<absolute path>:<NAME>:sha256:<hex>``: ``NAME`` is a
  :class:`~flinn.systems.base.ControlAffineSystem` (a ``FunctionSystem(f, g, dim)``), or a
  class or factory that returns one. Rebuilding the model reads the file again and refuses
  it in one line if it is gone or its SHA-256 changed;
* ``sindyc`` -> ``file:<run folder>/prior.py:MODEL:sha256:<hex>``: a model fitted to the
  run's training split when the run starts (:func:`fitted_prior`, with the fit the caller
  passes: the CLI and :func:`flinn.fit` give SINDYc's, which lives in a layer above
  training), written to the run folder as a prior file.

A checkpoint whose file prior moved with its run folder finds it there by name and SHA-256.

Every refusal is one line (ConfigError; the CLI exits 2).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..analytic import AnalyticLinearization
from ..data import Dataset
from ..errors import ConfigError, FlinnError
from ..plants.python_file import load_file_object
from ..systems import ControlAffineSystem, get_system
from .config import TrainConfig

__all__ = [
    "PRIOR_LEARNING_RATE",
    "SINDYC",
    "PriorFit",
    "check_prior",
    "fitted_prior",
    "prior_maps",
    "prior_system",
    "resolve_prior",
    "with_prior",
]

_NOMINAL = "nominal"
_FILE = "file:"
#: The prior fitted to the run's own data when it starts.
SINDYC = "sindyc"
#: A new prior run's learning rate where the user sets none: the recipes' (0.002-0.0069)
#: were tuned without a prior, and with one they make the validation error jump by orders
#: of magnitude between epochs (docs/prior.md, the learning-rate study); every prior run
#: measured there used this one.
PRIOR_LEARNING_RATE = 1e-3
#: A fit of a data-only prior: ``(training split, output state or None) -> (the fitted
#: system, the text of a --prior file whose MODEL() rebuilds it)``.
PriorFit = Callable[[Dataset, Sequence[int] | None], tuple[ControlAffineSystem, str]]
#: Training states the prior is checked on (phi, v and Newton's inverse).
_CHECKED = 4096


def resolve_prior(spec: str, system: str | None) -> str:
    """The recorded form of a ``--prior`` value (see the module docstring).

    ``system``: the run's built-in system name (needed by ``nominal``). Already recorded
    forms are returned as they are, after checking they can be rebuilt.
    """
    if not isinstance(spec, str) or not spec:
        raise ConfigError(
            f"--prior must be 'nominal', 'sindyc' or path/to/file.py:NAME, got {spec!r}"
        )
    if spec == SINDYC:
        return spec  # fitted when the run starts (fitted_prior)
    if spec == _NOMINAL:
        if system is None:
            raise ConfigError(
                "--prior nominal needs a built-in system (give --system): it is that "
                "system's uncertain model"
            )
        spec = f"{_NOMINAL}:{system}"
    elif not spec.startswith((_NOMINAL + ":", _FILE)):
        path, sep, name = spec.rpartition(":")
        if not sep or not path:
            raise ConfigError(
                f"--prior {spec}: give 'nominal', 'sindyc' or path/to/file.py:NAME "
                "(a FunctionSystem)"
            )
        where = Path(path).resolve()
        if where.suffix != ".py" or not where.is_file():
            raise ConfigError(f"--prior {spec}: no such .py file {str(where)!r}")
        prior_system(f"{_FILE}{where}:{name}:sha256:{_sha256(where)}")
        return f"{_FILE}{where}:{name}:sha256:{_sha256(where)}"
    prior_system(spec)
    return spec


def with_prior(config: TrainConfig, system: str | None) -> TrainConfig:
    """``config`` with its ``model.prior`` in the recorded form (unchanged without one).

    A prior given as the user gives it (``nominal``, ``path.py:NAME``) also sets
    ``model.input_hold = "foh"`` unless the config chose a hold: with the ramp the untrained
    prior in Algorithm 1 is the analytic baseline itself (docs/prior.md). A prior already in
    its recorded form (a resumed or fine-tuned run's config) keeps the hold it was trained
    with, so a run from before the ramp existed (no hold stored: the zero-order one) resumes
    as it was."""
    spec = config.model.prior
    if spec is None or spec == SINDYC:
        return config
    resolved = resolve_prior(spec, system)
    hold = config.model.input_hold
    if resolved != spec and hold is None:
        hold = "foh"
    if resolved == spec and hold == config.model.input_hold:
        return config
    model = dataclasses.replace(config.model, prior=resolved, input_hold=hold)
    return config.replace(model=model)


def fitted_prior(
    config: TrainConfig,
    train: Dataset,
    path: Path,
    fit: PriorFit | None,
    outputs: Sequence[int] | None = None,
) -> tuple[TrainConfig, str]:
    """``config`` with ``--prior sindyc`` fitted: ``fit`` on ``train`` (the training split),
    checked on its states (:func:`check_prior`), and recorded as the file prior ``path``
    (``prior.py`` in the run folder) with the ramp unless the config chose a hold.

    Returns the config and the file's text, for the caller to write to ``path`` (before the
    model is built). ConfigError (one line) if ``fit`` is None or the fitted model is no
    prior: the wrong input count, no relative degree n on the data, or a phi that Newton
    does not invert.
    """
    if fit is None:
        raise ConfigError(_NOT_FITTED)
    if train.m != 1:
        raise ConfigError(f"--prior sindyc: a prior has one input for now, the data {train.m}")
    system, text = fit(train, outputs)
    x = torch.as_tensor(np.concatenate([t.x for t in train]))
    try:
        check_prior(AnalyticLinearization(_one_input(system, SINDYC)), x, SINDYC)
    except ConfigError as exc:
        raise ConfigError(
            f"{exc}; the fitted model is no prior for these data: train without --prior, or "
            "give a nominal model (path/to/file.py:NAME)"
        ) from None
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    spec = f"{_FILE}{path.resolve()}:MODEL:sha256:{digest}"
    model = dataclasses.replace(
        config.model, prior=spec, input_hold=config.model.input_hold or "foh"
    )
    return config.replace(model=model), text


_NOT_FITTED = (
    "--prior sindyc is fitted to a run's training data when the run starts: use flinn "
    "train or flinn.fit(..., run_dir=...), or give the prior.py:MODEL file such a run wrote"
)


def prior_system(spec: str, near: Path | None = None) -> ControlAffineSystem:
    """The nominal model a recorded prior ``spec`` names (ConfigError if it cannot be).

    ``near``: a folder to look in, by file name and SHA-256, when a file prior is no longer
    at its recorded path (a run folder that moved with its ``prior.py``)."""
    if spec == SINDYC:
        raise ConfigError(_NOT_FITTED)
    if spec.startswith(_NOMINAL + ":"):
        name = spec[len(_NOMINAL) + 1 :]
        try:
            system = get_system(name)
        except KeyError:
            raise ConfigError(f"prior {spec!r}: no built-in system {name!r}") from None
        if not hasattr(system, "uncertain"):
            raise ConfigError(f"prior {spec!r}: {name} has no nominal (uncertain) model")
        return system.uncertain()
    if not spec.startswith(_FILE):
        raise ConfigError(f"prior {spec!r}: not 'nominal:<system>' nor 'file:<path>:<NAME>:...'")
    body, sep, digest = spec[len(_FILE) :].rpartition(":sha256:")
    path, _, name = body.rpartition(":")
    if not sep or not path or not name:
        raise ConfigError(f"prior {spec!r}: not 'file:<path>:<NAME>:sha256:<hex>'")
    where, beside = Path(path), None
    if not where.is_file() and near is not None and (near / where.name).is_file():
        beside = near / where.name
        where = beside if _sha256(beside) == digest else where
    if not where.is_file():
        other = f" ({beside} is another file: its SHA-256 differs)" if beside else ""
        raise ConfigError(f"--prior {where}:{name}: the file is gone{other}")
    if _sha256(where) != digest:
        raise ConfigError(
            f"--prior {where}:{name}: the file changed since the model was trained "
            f"(SHA-256 {_sha256(where)[:12]}..., recorded {digest[:12]}...)"
        )
    return _made_system(load_file_object(where, name, "--prior"), f"--prior {where}:{name}")


def prior_maps(
    spec: str, states: Tensor | None = None, near: Path | None = None
) -> AnalyticLinearization:
    """The prior's feedback linearization, checked on ``states`` (N, n) where given
    (``near``: as for :func:`prior_system`)."""
    lin = AnalyticLinearization(_one_input(prior_system(spec, near), spec))
    if states is not None:
        check_prior(lin, states, spec)
    return lin


def check_prior(lin: AnalyticLinearization, states: Tensor, spec: str) -> None:
    """Refuse (one line) a prior that does not fit training states ``(N, n)``: the wrong
    state dimension, f or g of the wrong shape or not finite, no relative degree n, a zero
    input gain, or a ``phi`` that Newton does not invert from the states' mean."""
    label = _label(spec)
    x = torch.as_tensor(states, dtype=torch.float64).reshape(-1, states.shape[-1])
    if x.shape[1] != lin.n:
        raise ConfigError(f"{label}: the prior has n = {lin.n} states, the data {x.shape[1]}")
    x = x[:: max(1, x.shape[0] // _CHECKED)]
    try:
        f, g = lin.model.f(x), lin.model.G(x)
    except Exception as exc:  # the user's f and g: any error is theirs
        raise ConfigError(f"{label}: f or g raised {type(exc).__name__}: {exc}") from None
    if tuple(f.shape) != tuple(x.shape) or tuple(g.shape) != (*x.shape, 1):
        raise ConfigError(
            f"{label}: f(x) must be (N, {lin.n}) and g(x) (N, {lin.n}) for x (N, {lin.n}); "
            f"got {tuple(f.shape)} and {tuple(g.shape)}"
        )
    if not (bool(torch.isfinite(f).all()) and bool(torch.isfinite(g).all())):
        raise ConfigError(f"{label}: f or g is not finite (NaN or inf) on the training states")
    try:
        lin.check(x)
        z = lin.phi(x)
        drift, gain = lin.drift_and_gain(x)
    except FlinnError as exc:
        raise ConfigError(f"{label}: {exc}") from None
    finite = torch.isfinite(z).all() & torch.isfinite(drift).all() & torch.isfinite(gain).all()
    if not bool(finite) or not bool((gain != 0).all()):
        raise ConfigError(f"{label}: phi, L_f^n h or a nonzero L_g L_f^(n-1) h fails there")
    _, res = lin.phi_inverse_residual(z, x.mean(dim=0).expand_as(x))
    bad = ~(res <= lin.newton_tol)
    if bool(bad.any()):
        raise ConfigError(
            f"{label}: Newton does not invert the prior's phi at {int(bad.sum())} of "
            f"{x.shape[0]} training states (from their mean)"
        )


def _one_input(system: ControlAffineSystem, spec: str) -> ControlAffineSystem:
    if system.m != 1:
        raise ConfigError(f"{_label(spec)}: a prior has one input for now, this has {system.m}")
    return system


def _made_system(obj: object, label: str) -> ControlAffineSystem:
    """``obj`` itself if it is a system, else what calling it returns (one line on error)."""
    if not isinstance(obj, ControlAffineSystem):
        if not callable(obj):
            raise ConfigError(f"{label}: a {type(obj).__name__}, not a FunctionSystem")
        try:
            obj = obj()
        except Exception as exc:  # the user's factory
            raise ConfigError(f"{label}: calling it raised {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, ControlAffineSystem):
        raise ConfigError(f"{label}: gives a {type(obj).__name__}, not a FunctionSystem")
    return obj


def _label(spec: str) -> str:
    if spec.startswith(_FILE):
        body = spec[len(_FILE) :].rpartition(":sha256:")[0]
        return f"--prior {body}"
    return f"--prior {spec}"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
