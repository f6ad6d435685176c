"""The MPC controller as a numpy file, and its runtime: numpy and the QP solver alone.

:func:`export_mpc_numpy` writes the model's weights (as the numpy controller export does) and
the MPC's settings; :class:`NumpyMPCController` reads them and runs the same law as
:class:`~flinn.feedback.mpc.MPCController`, the step of :class:`~flinn.feedback.mpc_core.
MPCCore`, on :class:`~flinn.export.numpy_runtime.NumpyModel`'s maps. The Jacobian of ``phi``
is a central difference here (autograd in torch): the two agree to about 1e-9.

To run it on a target without flinn, copy ``export/numpy_runtime.py``, this file,
``feedback/mpc_core.py`` and ``feedback/qp.py`` (numpy, scipy and the solver; nothing else).
A C target needs the same pieces in C: the model maps (the C export has them), the condensed
QP of ``MPCCore._program`` (dense matrix products, ``N m`` variables) and DAQP's C library,
which is what the Python package wraps.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..feedback.mpc_core import MPCCore, MPCSettings, MPCStep
from .numpy_runtime import NumpyModel

__all__ = ["FORMAT_MPC", "NumpyMPCController", "NumpyMaps", "export_mpc_numpy"]

#: The header word of an MPC export (a linear-controller reader refuses it).
FORMAT_MPC = "flinn-numpy-mpc"
VERSION_MPC = 1


def export_mpc_numpy(ctrl: Any, path: str | Path) -> Path:
    """Write the :class:`~flinn.feedback.mpc.MPCController` ``ctrl`` as one ``.npz`` file
    (weights plus a JSON header), read by :meth:`NumpyMPCController.load`."""
    from .formats import numpy_payload, refuse_prior, write_numpy

    refuse_prior(ctrl.model, "the numpy MPC format")
    path = Path(path)
    payload = numpy_payload(ctrl.model, ctrl.settings.to_dict())
    meta = json.loads(str(payload["__meta__"]))
    meta["model_version"], meta["format"], meta["version"] = (
        meta["version"],
        FORMAT_MPC,
        VERSION_MPC,
    )
    payload["__meta__"] = np.array(json.dumps(meta))
    write_numpy(payload, path)
    return path


class NumpyMaps:
    """:class:`NumpyModel` as the maps :class:`MPCCore` reads: ``alpha (B, m)``,
    ``beta (B, m, m)`` and ``d phi / d x`` by central differences."""

    def __init__(self, model: NumpyModel) -> None:
        self.model, self.m = model, model.m
        self._h = 1e-5 * np.asarray(model.x_std, dtype=np.float64).reshape(-1)

    def phi(self, x: np.ndarray) -> np.ndarray:
        return self.model.phi(x)

    def phi_inverse(self, z: np.ndarray) -> np.ndarray:
        return self.model.phi_inverse(z)

    def alpha_beta(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        alpha, beta = self.model.alpha_beta(x)
        return alpha.reshape(len(x), self.m), beta.reshape(len(x), self.m, self.m)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``(B, n) -> (B, n, n)``, column ``j`` from ``phi(x +- h_j e_j)`` in one batch."""
        batch, n = x.shape
        steps = np.diag(self._h)  # (n, n)
        points = np.concatenate([x[:, None] + steps, x[:, None] - steps], axis=1)
        z = self.model.phi(points.reshape(-1, n)).reshape(batch, 2, n, n)
        return np.swapaxes((z[:, 0] - z[:, 1]) / (2.0 * self._h[:, None]), 1, 2)


class NumpyMPCController:
    """The exported MPC: ``reset(batch)``, ``u = ctrl(x)`` every :attr:`dt` (``(B,)``,
    ``(B, m)`` for several inputs), :attr:`last_step` (:class:`MPCStep`: fallback flags,
    solve times), as the torch controller."""

    def __init__(self, model: NumpyModel, settings: MPCSettings) -> None:
        self.model, self.settings = model, settings
        self.n, self.m, self.dt = model.n, model.m, model.dt
        self.core = MPCCore(NumpyMaps(model), model.A, model.B, settings)
        self.last_step: MPCStep | None = None

    @classmethod
    def load(cls, path: str | Path) -> NumpyMPCController:
        """Read a file written by :func:`export_mpc_numpy`."""
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["__meta__"]))
            if meta.get("format") != FORMAT_MPC or meta.get("version") != VERSION_MPC:
                raise ValueError(f"{path} is not a flinn numpy MPC export (version {VERSION_MPC})")
            weights = {k: data[k].astype(np.float64) for k in data.files if k != "__meta__"}
        return cls(NumpyModel(weights, meta), MPCSettings.from_dict(meta["controller"]))

    def reset(self, batch: int | None = None) -> None:
        """Forget every loop, for ``batch`` new ones (None: sized at the next call)."""
        self.core.reset(batch)
        self.last_step = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The input to hold over the next period for finite states ``x`` ``(B, n)``."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n or not np.isfinite(x).all():
            raise ValueError(f"x must be a finite (batch, {self.n}) array, got {x.shape}")
        self.last_step = self.core.step(x)
        return self.last_step.u.copy() if self.m > 1 else self.last_step.u[:, 0].copy()
