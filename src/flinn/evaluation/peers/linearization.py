"""The analytic feedback linearization of an identified SINDYc model: a model-based peer.

The paper's analytic baseline needs a prior model of the system (the slightly wrong ``d``
values); this peer needs none. SINDYc identifies ``f`` and ``g`` from the same training data
(hyper-parameters chosen on the validation split by open-loop error), they become a
:class:`~flinn.systems.FunctionSystem`, and :class:`~flinn.analytic.AnalyticLinearization`
differentiates them (output ``h = x1``) exactly as it does the prior model. Predictions run the
paper's procedure (section IV.B) through
:func:`~flinn.evaluation.analytic_prediction.baseline_predict`:

* with the true system known, the Brunovsky chain is driven by ``v`` computed on the true
  state, integrated alongside from the recorded initial state with the exact input (the
  excitation in the metadata, else the samples interpolated linearly), as for ``analytic``;
* without one (logs of an unknown system), the recorded states stand in for the true state:
  it is reset to the recorded sample at every sample time and carried between samples by the
  identified model.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ...analytic import AnalyticLinearization
from ...data import Dataset
from ...errors import DataError, FlinnError
from ...systems import ControlAffineSystem
from ..analytic_prediction import baseline_predict
from ..baseline import dataset_input
from .base import Peer, PeerPrediction, UnsupportedData
from .sindyc import SINDYc, require_pysindy

__all__ = ["SINDYcLinearization"]


class SINDYcLinearization(Peer):
    """Feedback linearization (autodiff Lie derivatives) of the model SINDYc identifies.

    Args:
        identified: an already fitted :class:`SINDYc` to linearize (its fit time is then the
            one reported); default: fit one in :meth:`fit` with its own default grid.
        grid: passed to the SINDYc fit when ``identified`` is None.
        batch_size: trajectories integrated together in :meth:`predict`.

    Attributes (after fit): ``sindyc`` (the identified model), ``linearization``.
    """

    name = "sindyc-fl"
    extra = "peers"

    def __init__(
        self, identified: SINDYc | None = None, grid: Any = None, batch_size: int = 50
    ) -> None:
        super().__init__(None)
        self.sindyc = identified if identified is not None else SINDYc(grid=grid)
        self.batch_size = int(batch_size)

    @classmethod
    def check_available(cls) -> None:
        require_pysindy()

    def candidates(self, train: Dataset) -> list[dict[str, Any]]:
        return [{}]

    def fit(
        self,
        train: Dataset,
        validation: Dataset | None = None,
        log: Callable[[str], None] | None = None,
    ) -> SINDYcLinearization:
        """Fit SINDYc (unless given fitted; ``log`` as :meth:`Peer.fit`) and build its
        linearization. Returns ``self``."""
        self.check_available()
        if train.m != 1:
            raise UnsupportedData(
                f"{self.name} supports single-input data only (the data have {train.m} inputs)"
            )
        if not self.sindyc._fitted:
            self.sindyc.fit(train, validation, log)
        self._linearize()
        self.hyperparameters = dict(self.sindyc.hyperparameters or {})
        self.selection = self.sindyc.selection
        self.fit_seconds = self.sindyc.fit_seconds
        return self

    def _fit(self, train: Dataset, hyperparameters: Mapping[str, Any]) -> None:
        self.sindyc._fit(train, hyperparameters)
        self._linearize()

    def _linearize(self) -> None:
        self.linearization = AnalyticLinearization(self.sindyc.identified_system())
        self._bound = self.sindyc._bound
        self._fitted = True

    def predict(
        self, dataset: Dataset, system: ControlAffineSystem | None = None
    ) -> PeerPrediction:
        """Predictions through the linearization; ``system`` is the true one where known."""
        self._require_fit()
        if not dataset.is_dense:
            raise DataError(f"{self.name} needs trajectories of one length (a dense dataset)")
        if system is not None and system.n != dataset.n:
            raise DataError(f"dataset has {dataset.n} states but the system has {system.n}")
        u_all, _ = dataset_input(dataset)
        x_data = dataset.x
        x_hat = np.full_like(x_data, np.nan)
        for start in range(0, dataset.num_trajectories, self.batch_size):
            rows = slice(start, min(start + self.batch_size, dataset.num_trajectories))

            def u_fn(t: float, rows: slice = rows) -> Tensor:
                return u_all(t)[rows]

            x0 = torch.from_numpy(np.ascontiguousarray(x_data[rows, 0]))
            try:
                pred = baseline_predict(
                    system if system is not None else self.linearization.model,
                    self.linearization,
                    x0,
                    u_fn,
                    dataset.times,
                    restart=None if system is not None else np.array(x_data[rows]),
                )
            except FlinnError:
                continue  # the integration failed: this batch counts as blown up
            x_hat[rows] = pred.x_hat
        limit = np.asarray(self._bound)
        bad = ~(np.isfinite(x_hat).all(axis=2) & (np.abs(x_hat) <= limit).all(axis=2))
        first = np.where(bad.any(axis=1), bad.argmax(axis=1), x_hat.shape[1])
        preds = []
        for i, k in enumerate(first):
            p = x_hat[i].copy()
            p[k:] = np.nan
            preds.append(p)
        return PeerPrediction(x_hat=preds, blown_up=first < x_hat.shape[1])
