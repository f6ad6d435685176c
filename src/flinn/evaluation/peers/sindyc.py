"""SINDYc from pysindy 2.x with a control-affine library, rolled out by flinn's batched RK4.

The library is control-affine by construction, ``x' = Theta_f(x) xi_f + (Theta_g(x) xi_g) u``,
with ``Theta_f`` the monomials of x up to ``degree`` (plus ``sin(k x_i)``, ``cos(k x_i)`` for
k <= ``fourier``, and with ``products`` those times every monomial of degree 1 to
``degree - 1``, as ``x1 sin(x2)``) and ``Theta_g`` the monomials up to ``degree - 1``: the
systems flinn learns are control-affine, and the identified ``f`` and ``g`` then feed the
analytic feedback linearization (:mod:`flinn.evaluation.peers.linearization`). pysindy builds
the library (``GeneralizedLibrary``) and runs the sparse regression (``STLSQ``, on the
compressed problem of :mod:`flinn.evaluation.peers.stlsq`: the same coefficients at a
fraction of the cost); flinn evaluates the same features in torch, checked against
pysindy's own at every fit, so that every trajectory of a dataset rolls out at once in
:func:`flinn.simulate.rk4_step` with the logged inputs held over each period.
(``SINDy.simulate`` integrates one trajectory at a time with LSODA, interpolates an input
array cubically and drops the last sample: 3-60 s per trajectory.)

Things a pysindy user meets, handled here:

* ``STLSQ``'s threshold acts on the raw coefficients. Continuous time: coefficients of
  ``x'``. :class:`DiscreteSINDYc` (``ps.DiscreteSINDy``, the former ``discrete_time=True``)
  regresses the scaled increment ``(x[k+1] - x[k]) / dt`` rather than ``x[k+1]``, so that its
  coefficients, and the thresholds that act on them, do not scale with dt; the model is
  ``x[k+1] = x[k] + dt Theta(x[k], u[k]) xi``.
* pysindy is optional (``pip install flinn[peers]``) and imported only when a fit starts.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from ...data import Dataset
from ...errors import ArgumentError, DataError
from ...systems import ControlAffineSystem, FunctionSystem
from .base import MissingExtra, Peer, PeerPrediction
from .rollout import rollout_map, rollout_ode
from .stlsq import compressed_stlsq

__all__ = ["AffineFeatures", "DiscreteSINDYc", "SINDYc", "require_pysindy"]


def require_pysindy() -> Any:
    """The ``pysindy`` module, or :class:`MissingExtra` naming the extra that installs it."""
    try:
        import pysindy
    except ImportError:
        raise MissingExtra("SINDYc needs pysindy 2.x: pip install flinn[peers]") from None
    return pysindy


@dataclass(frozen=True)
class AffineFeatures:
    """The control-affine library in torch, in pysindy's column order.

    ``Theta(x, u) = [poly_f(x), fourier(x), fourier(x) (x) poly_p(x), poly_g(x) * u]`` where
    ``poly_*`` are pysindy's ``PolynomialLibrary`` columns (``powers_f`` (m_f, n),
    ``powers_g`` (m_g, n) with the constant, ``powers_p`` (m_p, n) without it, or None for no
    products), ``fourier(x)`` is, for k = 1..``fourier``, for each state i,
    ``sin(k x_i), cos(k x_i)``, and the products run over the Fourier columns (outer) and the
    ``poly_p`` columns (inner), pysindy's ``TensoredLibrary`` order.
    """

    powers_f: np.ndarray
    powers_g: np.ndarray
    fourier: int
    powers_p: np.ndarray | None = None

    @property
    def drift_size(self) -> int:
        """Number of columns of the drift part ``[poly_f, fourier, products]``."""
        waves = 2 * self.fourier * self.powers_f.shape[1]
        products = waves * len(self.powers_p) if self.powers_p is not None else 0
        return len(self.powers_f) + waves + products

    @cached_property
    def _picks(self) -> tuple[int, Tensor, Tensor, Tensor | None]:
        """The largest power, and per polynomial part (f, g, p) the selection of the power
        table's columns (:func:`_power_table`) that its monomials multiply: computed once,
        not at every evaluation of a rollout."""
        parts = [self.powers_f, self.powers_g] + ([] if self.powers_p is None else [self.powers_p])
        top = max(int(p.max(initial=0)) for p in parts)
        picks = [_selection(p, top) for p in parts]
        return top, picks[0], picks[1], picks[2] if self.powers_p is not None else None

    def _table(self, x: Tensor) -> Tensor:
        return _power_table(x, self._picks[0])

    def drift(self, x: Tensor, table: Tensor | None = None) -> Tensor:
        """``[poly_f(x), fourier(x), products]`` for states (batch, n); ``table``: the power
        table of ``x`` where the caller has it."""
        table = self._table(x) if table is None else table
        _, pick_f, _, pick_p = self._picks
        cols = [_monomials(table, pick_f, self.powers_f.shape)]
        for k in range(1, self.fourier + 1):
            sin, cos = torch.sin(k * x), torch.cos(k * x)
            cols.append(torch.stack([sin, cos], dim=2).reshape(x.shape[0], -1))
        if self.powers_p is not None and pick_p is not None and self.fourier:
            waves = torch.cat(cols[1:], dim=1)
            poly = _monomials(table, pick_p, self.powers_p.shape)
            cols.append((waves.unsqueeze(2) * poly.unsqueeze(1)).reshape(x.shape[0], -1))
        return torch.cat(cols, dim=1)

    def gain(self, x: Tensor, table: Tensor | None = None) -> Tensor:
        """``poly_g(x)`` for states (batch, n); the input columns are these times u."""
        table = self._table(x) if table is None else table
        return _monomials(table, self._picks[2], self.powers_g.shape)

    def __call__(self, x: Tensor, u: Tensor) -> Tensor:
        """``Theta(x, u)`` for states (batch, n) and inputs (batch,) or (batch, m).

        With m inputs the input columns are ``poly_g(x)_i u_j``, i outer and j inner
        (pysindy's tensor-product order).
        """
        table = self._table(x)
        gain = self.gain(x, table)
        if u.ndim == 1:
            return torch.cat([self.drift(x, table), gain * u[:, None]], dim=1)
        products = (gain.unsqueeze(2) * u.unsqueeze(1)).reshape(x.shape[0], -1)
        return torch.cat([self.drift(x, table), products], dim=1)


def _power_table(x: Tensor, top: int) -> Tensor:
    """``[x ** 0, x ** 1, ..., x ** top]`` side by side, (batch, (top + 1) n), by products:
    ``pow`` with a tensor of integer exponents took 70% of a rollout. Column ``k n + i`` is
    ``x_i ** k`` whatever ``top`` is, so every polynomial part reads one table."""
    table = [torch.ones_like(x)]
    for _ in range(top):
        table.append(table[-1] * x)
    return torch.cat(table, dim=1)


def _selection(powers: np.ndarray, top: int) -> Tensor:
    """The columns of :func:`_power_table` (powers up to ``top``) for powers (m, n), as a 0/1
    matrix ((top + 1) n, m n) whose column ``j n + i`` picks ``x_i ** powers[j, i]``."""
    m, n = powers.shape
    picked = (powers * n + np.arange(n)).reshape(-1)
    selection = np.zeros(((top + 1) * n, m * n))
    selection[picked, np.arange(m * n)] = 1.0
    return torch.from_numpy(selection)


def _monomials(table: Tensor, selection: Tensor, shape: tuple[int, ...]) -> Tensor:
    """``prod_i x_i ** powers[j, i]``, (batch, m), from the power table of x and the
    selection (:func:`_selection`) of powers of shape (m, n).

    A product with a 0/1 matrix and of factors, not an index and ``Tensor.prod``: their
    gradients (a scatter with repeated indices, a cumprod) are what the ONNX export of a
    ``--prior sindyc`` model's Lie derivatives cannot write."""
    picked = (table @ selection.to(table)).reshape(table.shape[0], *shape)
    out = picked[..., 0]
    for i in range(1, shape[-1]):
        out = out * picked[..., i]
    return out


def _library(
    ps: Any, n: int, degree: int, fourier: int, products: bool = False, inputs: int = 1
) -> Any:
    """pysindy's control-affine library on inputs ``[x_1..x_n, u_1..u_m]``.

    Libraries: poly_f, [fourier, [poly_p]], poly_g, u; the tensor products fourier x poly_p
    and poly_g x u are kept, poly_p, poly_g and u alone are not.
    """
    states = list(range(n))
    libs, columns, tensors = [ps.PolynomialLibrary(degree=degree)], [states], []
    if fourier:
        libs.append(ps.FourierLibrary(n_frequencies=fourier))
        columns.append(states)
        if products and degree > 1:
            libs.append(ps.PolynomialLibrary(degree=degree - 1, include_bias=False))
            columns.append(states)
            tensors.append([len(libs) - 2, len(libs) - 1])
    libs += [
        ps.PolynomialLibrary(degree=degree - 1),
        ps.PolynomialLibrary(degree=1, include_bias=False),
    ]
    columns += [states, list(range(n, n + inputs))]
    tensors.append([len(libs) - 2, len(libs) - 1])
    rows = [[int(i in pair) for i in range(len(libs))] for pair in tensors]
    excluded = [pair[1] for pair in tensors[:-1]] + tensors[-1]
    return ps.GeneralizedLibrary(
        libs, tensor_array=rows, inputs_per_library=columns, exclude_libraries=excluded
    )


class SINDYc(Peer):
    """Sparse identification of ``x' = f(x) + g(x) u`` (pysindy's ``SINDy`` with ``STLSQ``).

    Hyper-parameters: ``degree`` (monomials of f up to it, of g up to ``degree - 1``),
    ``fourier`` (sin/cos frequencies of each state in f, 0 for none), ``products`` (also the
    Fourier terms times the monomials up to ``degree - 1``), ``threshold`` (STLSQ,
    on raw coefficients of ``x'``) and ``alpha`` (STLSQ's ridge, default 1e-6). Derivatives
    are pysindy's default centred finite differences.

    Args:
        grid: hyper-parameter settings to choose from (default: :meth:`candidates`).
        substeps: RK4 steps per sampling period in rollouts; default: enough for steps of at
            most 1 ms.

    Attributes (after fit): ``model`` (the fitted pysindy estimator), ``features``
    (:class:`AffineFeatures`), ``coefficients`` (n, columns), ``equations`` (pysindy's).
    """

    name = "sindyc"
    extra = "peers"
    discrete: ClassVar[bool] = False

    def __init__(self, grid: Any = None, substeps: int | None = None) -> None:
        super().__init__(grid)
        if substeps is not None and (isinstance(substeps, bool) or int(substeps) < 1):
            raise ArgumentError(f"{self.name}: substeps must be a positive integer")
        self.substeps = substeps

    @classmethod
    def check_available(cls) -> None:
        require_pysindy()

    def candidates(self, train: Dataset) -> list[dict[str, Any]]:
        libraries = [(0, False), (1, False), (1, True)]  # (fourier, products)
        return [
            {"degree": d, "fourier": f, "products": p, "threshold": t}
            for d in (2, 3, 4)
            for f, p in libraries
            for t in (0.0, 0.01, 0.1)
        ]

    def _fit(self, train: Dataset, hyperparameters: Mapping[str, Any]) -> None:
        ps = require_pysindy()
        hp = dict(hyperparameters)
        degree, fourier = int(hp.get("degree", 3)), int(hp.get("fourier", 0))
        products = bool(hp.get("products", False)) and fourier > 0 and degree > 1
        threshold, alpha = float(hp.get("threshold", 0.0)), float(hp.get("alpha", 1e-6))
        if degree < 1 or fourier < 0 or not threshold >= 0 or not alpha >= 0:
            raise ArgumentError(
                f"{self.name}: need degree >= 1, fourier >= 0, threshold >= 0 and alpha >= 0, "
                f"got {hp}"
            )
        n, dt = train.n, train.dt
        library = _library(ps, n, degree, fourier, products, train.m)
        optimizer = compressed_stlsq(ps, threshold, alpha)
        xs = [np.array(t.x) for t in train]
        us = [np.array(t.u).reshape(len(t.u), -1) for t in train]
        with warnings.catch_warnings():
            # STLSQ warns when a threshold removes every term: that candidate simply scores
            # badly on validation, which is the verdict that matters.
            warnings.simplefilter("ignore", UserWarning)
            model = _fit_concatenated(ps, library, optimizer, xs, us, dt, self.discrete)
        lib0 = library.libraries
        features = AffineFeatures(
            powers_f=np.asarray(lib0[0].powers_, dtype=np.int64),
            powers_g=np.asarray(lib0[-2].powers_, dtype=np.int64),
            fourier=fourier,
            powers_p=np.asarray(lib0[2].powers_, dtype=np.int64) if products else None,
        )
        u_check = us[0][:64, 0] if train.m == 1 else us[0][:64]
        _check_features(features, library, xs[0][:64], u_check)
        self.model = model
        self.features = features
        self.coefficients = np.asarray(model.coefficients(), dtype=np.float64)
        self._coef_t = torch.from_numpy(self.coefficients.T.copy())
        self._dt = dt
        self._inputs = train.m
        self._fitted_on(train)

    @property
    def equations(self) -> list[str]:
        """pysindy's printed right-hand sides (``x0, x1, ..., u0`` for the states and u)."""
        self._require_fit()
        return self.model.equations()

    def rhs(self, x: Tensor, u: Tensor) -> Tensor:
        """The identified ``x' = Theta(x, u) xi`` (discrete: the scaled increment), (batch, n)."""
        return self.features(x, u) @ self._coef_t

    def f(self, x: Tensor) -> Tensor:
        """The identified drift ``f(x)`` for states (batch, n), (batch, n)."""
        return self.features.drift(x) @ self._coef_t[: self.features.drift_size]

    def g(self, x: Tensor) -> Tensor:
        """The identified input field ``g(x)`` for states (batch, n): (batch, n), or
        (batch, n, m) for m inputs."""
        coef = self._coef_t[self.features.drift_size :]
        if self._inputs == 1:
            return self.features.gain(x) @ coef
        gain = self.features.gain(x)  # (batch, m_g); coef rows are (m_g, m) flattened
        return torch.einsum("bi,ijn->bnj", gain, coef.reshape(gain.shape[1], self._inputs, -1))

    def identified_system(self) -> FunctionSystem:
        """The identified model as a :class:`~flinn.systems.FunctionSystem` (float64 torch).

        Single-input models only (a ``FunctionSystem`` has one input).
        """
        self._require_fit()
        if self._inputs != 1:
            raise DataError(
                f"{self.name}: the identified system has {self._inputs} inputs; "
                "only a single-input model becomes a FunctionSystem"
            )
        box = (-self._bound / 100.0, self._bound / 100.0)
        return FunctionSystem(self.f, self.g, dim=len(self._bound), box=box, name=self.name)

    def predict(
        self, dataset: Dataset, system: ControlAffineSystem | None = None
    ) -> PeerPrediction:
        self._require_fit()
        if self.discrete:
            dt = dataset.dt
            return rollout_map(dataset, lambda x, u: x + dt * self.rhs(x, u), self._bound)
        substeps = self.substeps or max(1, math.ceil(dataset.dt / 1e-3 - 1e-9))
        return rollout_ode(dataset, self.rhs, self._bound, substeps)


class DiscreteSINDYc(SINDYc):
    """SINDYc in discrete time (``ps.DiscreteSINDy``) on the scaled increment, see above."""

    name = "sindyc-discrete"
    discrete = True


def _fit_concatenated(
    ps: Any,
    library: Any,
    optimizer: Any,
    xs: list[np.ndarray],
    us: list[np.ndarray],
    dt: float,
    discrete: bool,
) -> Any:
    """A pysindy model fitted on every trajectory's samples stacked into one array.

    The targets are made per trajectory first, so that nothing crosses a trajectory's end:
    pysindy's own centred differences (continuous) or the scaled increments (discrete).
    pysindy would stack the same rows itself, but it builds the library one trajectory at a
    time, which took about a minute for the 960 trajectories of C3's paper-set fit split;
    one stacked array takes one pass. The regression, and so the coefficients, are the same.
    """
    if discrete:
        model = ps.DiscreteSINDy(optimizer=optimizer, feature_library=library)
        x = np.concatenate([x[:-1] for x in xs])
        x_next = np.concatenate([(x[1:] - x[:-1]) / dt for x in xs])
        model.fit(x, t=dt, x_next=x_next, u=np.concatenate([u[:-1] for u in us]))
        return model
    model = ps.SINDy(optimizer=optimizer, feature_library=library)
    differences = model.differentiation_method
    x_dot = np.concatenate([np.asarray(differences(x, t=dt)) for x in xs])
    model.fit(np.concatenate(xs), t=dt, x_dot=x_dot, u=np.concatenate(us))
    return model


def _check_features(features: AffineFeatures, library: Any, x: np.ndarray, u: np.ndarray) -> None:
    """flinn's torch columns must equal pysindy's; anything else is our bug, not the user's."""
    ours = features(torch.from_numpy(x), torch.from_numpy(u)).numpy()
    theirs = np.asarray(library.transform(np.column_stack([x, u])), dtype=np.float64)
    if ours.shape != theirs.shape or not np.allclose(ours, theirs, rtol=1e-10, atol=1e-12):
        raise RuntimeError(
            f"SINDYc: flinn's library columns {ours.shape} differ from pysindy's {theirs.shape}"
        )
