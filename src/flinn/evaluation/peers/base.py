"""The interface every peer model shares: fit on training data, predict open loop, select.

A *peer* is an established identification method that flinn is compared with (DMDc, EDMDc,
SINDYc). Each one is fit on the same training trajectories as flinn's model; its
hyper-parameters are chosen on a validation split of that training data only (never on the
test set), then it is refit on the whole training data with the chosen values. Predictions
are open-loop rollouts from each trajectory's first recorded state, driven by the logged
inputs, exactly like :func:`flinn.evaluation.prediction.predict_dataset` for flinn's model.
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ...data import Dataset
from ...errors import ArgumentError, DataError, FlinnError
from ...systems import ControlAffineSystem

__all__ = [
    "GUARD_FACTOR",
    "MissingExtra",
    "Peer",
    "PeerPrediction",
    "Selection",
    "UnsupportedData",
    "guard_bound",
    "validation_score",
]


class MissingExtra(FlinnError):
    """A peer needs an optional dependency that is not installed (names the extra)."""


class UnsupportedData(DataError):
    """A peer cannot model this kind of data (e.g. a single-input method on two inputs)."""


@dataclass(frozen=True)
class PeerPrediction:
    """Open-loop predictions of a peer on a dataset.

    Attributes:
        x_hat: one float64 array (K_i+1, n) per trajectory; sample 0 is the recorded initial
            state. A trajectory that blew up is NaN from the sample where it left the guard
            bound (or became non-finite) on.
        blown_up: (N,) bool, True where the rollout blew up.
    """

    x_hat: list[np.ndarray]
    blown_up: np.ndarray


@dataclass(frozen=True)
class Selection:
    """How a peer's hyper-parameters were chosen on the validation split.

    Attributes:
        chosen: the winning hyper-parameters.
        scores: one ``(hyper-parameters, blown_up_fraction, error)`` per candidate tried,
            where ``error`` is the mean over validation samples and states of
            |x_hat - x| / std(x) (state std over the training split), over the trajectories
            that did not blow up (inf if all did).
        seconds: wall-clock time of the whole search, seconds.
    """

    chosen: dict[str, Any]
    scores: list[tuple[dict[str, Any], float, float]]
    seconds: float


def validation_score(
    prediction: PeerPrediction, dataset: Dataset, scale: np.ndarray
) -> tuple[float, float]:
    """``(blown_up_fraction, normalized mean |error|)`` of a prediction; lower is better.

    Candidates are compared by the fraction of blown-up trajectories first, then by the error
    over the others: a model that blows up on validation data loses to one that does not,
    however small its error elsewhere.
    """
    blown = prediction.blown_up
    errors = [
        (np.abs(p - t.x) / scale).mean()
        for p, t, b in zip(prediction.x_hat, dataset, blown, strict=True)
        if not b
    ]
    fraction = float(np.mean(blown)) if len(blown) else 0.0
    return fraction, float(np.mean(errors)) if errors else math.inf


#: A trajectory is blown up once |x_i| exceeds this many times the training data's max |x_i|.
GUARD_FACTOR = 100.0


def guard_bound(train: Dataset, factor: float = GUARD_FACTOR) -> np.ndarray:
    """Per-state guard bound (n,): ``factor * max |x_i|`` over the training samples."""
    x = np.concatenate([t.x for t in train])
    peak = np.abs(x).max(axis=0)
    return factor * np.where(peak > 0, peak, 1.0)


class Peer(abc.ABC):
    """A peer model: ``fit(train, validation)`` then ``predict(dataset)``.

    Subclasses implement :meth:`candidates` (the hyper-parameter grid), :meth:`_fit` (fit one
    setting on a dataset) and :meth:`predict`. After :meth:`fit`: ``hyperparameters`` (the
    chosen setting), ``selection`` (the search) and ``fit_seconds`` (the final fit on the
    whole training data, seconds) are set.

    Attributes:
        name: the registry name (``"dmdc"``, ``"edmdc"``, ...).
        extra: the optional extra that installs its dependencies, or None.
    """

    name: ClassVar[str]
    extra: ClassVar[str | None] = None

    def __init__(self, grid: Iterable[Mapping[str, Any]] | None = None) -> None:
        self._grid = None if grid is None else [dict(g) for g in grid]
        if self._grid is not None and not self._grid:
            raise ArgumentError(f"{self.name}: the hyper-parameter grid is empty")
        self.hyperparameters: dict[str, Any] | None = None
        self.selection: Selection | None = None
        self.fit_seconds: float | None = None
        self._fitted = False

    # -- what subclasses provide -------------------------------------------------------------

    @abc.abstractmethod
    def candidates(self, train: Dataset) -> list[dict[str, Any]]:
        """The default hyper-parameter grid for ``train`` (used unless a grid was given)."""

    @abc.abstractmethod
    def _fit(self, train: Dataset, hyperparameters: Mapping[str, Any]) -> None:
        """Fit one setting on ``train`` (replaces any earlier fit); sets ``self._fitted``."""

    @abc.abstractmethod
    def predict(
        self, dataset: Dataset, system: ControlAffineSystem | None = None
    ) -> PeerPrediction:
        """Open-loop rollouts from each trajectory's first state with its logged inputs."""

    @classmethod
    def check_available(cls) -> None:
        """Raise :class:`MissingExtra` when this peer's optional dependency is missing."""
        return None  # the built-in peers without an extra need nothing

    # -- shared ------------------------------------------------------------------------------

    def fit(
        self,
        train: Dataset,
        validation: Dataset | None = None,
        log: Callable[[str], None] | None = None,
    ) -> Peer:
        """Choose hyper-parameters on ``validation``, then refit on ``train + validation``.

        With one candidate (or no validation set) the search is skipped. ``log`` gets one
        line per candidate tried (its validation score and the search's seconds so far)
        and one before the final fit. Returns ``self``.
        """
        self.check_available()
        _check_training(train, self.name)
        if validation is not None:
            _check_like(train, validation, self.name)
        grid = self._grid if self._grid is not None else self.candidates(train)
        start = time.perf_counter()
        scores: list[tuple[dict[str, Any], float, float]] = []
        if validation is not None and len(grid) > 1:
            scale = _state_scale(train)
            for number, candidate in enumerate(grid, 1):
                try:
                    self._fit(train, candidate)
                except (np.linalg.LinAlgError, FloatingPointError):
                    scores.append((candidate, 1.0, math.inf))
                else:
                    score = validation_score(self.predict(validation), validation, scale)
                    scores.append((candidate, *score))
                if log is not None:
                    log(_candidate_line(self.name, number, len(grid), scores[-1], start))
            chosen = min(scores, key=lambda s: (s[1], s[2]))[0]
        else:
            chosen = grid[0]
        searched = time.perf_counter() - start
        whole = train if validation is None else train.concatenate(validation)
        if log is not None:
            log(f"{self.name}: final fit on {whole.num_trajectories} trajectories, {chosen}")
        start = time.perf_counter()
        self._fit(whole, chosen)
        self.fit_seconds = time.perf_counter() - start
        self.hyperparameters = dict(chosen)
        self.selection = Selection(chosen=dict(chosen), scores=scores, seconds=searched)
        return self

    def _fitted_on(self, train: Dataset) -> None:
        """Mark a fit on ``train`` done; its rollouts are guarded by :func:`guard_bound`."""
        self._bound = guard_bound(train)
        self._fitted = True

    def _require_fit(self) -> None:
        if not self._fitted:
            raise FlinnError(f"{self.name} is not fitted: call fit(train, validation) first")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(hyperparameters={self.hyperparameters!r})"


def _candidate_line(
    name: str, number: int, total: int, score: tuple[dict[str, Any], float, float], start: float
) -> str:
    """One progress line of a hyper-parameter search: the candidate and its score."""
    candidate, blown_up, error = score
    settings = ", ".join(f"{k}={v}" for k, v in candidate.items()) or "-"
    return (
        f"{name}: candidate {number}/{total} ({settings}): validation error {error:.4g}, "
        f"blown up {blown_up:.0%} [{time.perf_counter() - start:.0f} s]"
    )


def _check_training(train: Dataset, name: str) -> None:
    if not isinstance(train, Dataset):
        raise ArgumentError(f"{name}: training data must be a flinn Dataset")


def _check_like(train: Dataset, other: Dataset, name: str) -> None:
    if other.n != train.n or not abs(other.dt - train.dt) <= 1e-9 * train.dt:
        raise DataError(
            f"{name}: validation data ({other.n} states, dt {other.dt:g} s) does not match the "
            f"training data ({train.n} states, dt {train.dt:g} s)"
        )
    if other.m != train.m:
        raise DataError(
            f"{name}: validation data have {other.m} inputs but the training data have {train.m}"
        )


def _state_scale(dataset: Dataset) -> np.ndarray:
    """Per-state standard deviation over every sample (1 where a state is constant)."""
    x = np.concatenate([t.x for t in dataset])
    std = x.std(axis=0)
    return np.where(std > 0, std, 1.0)
