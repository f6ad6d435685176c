"""The compressed STLSQ: the triangular factor's algebra, and pysindy's own fit reproduced."""

from __future__ import annotations

import numpy as np
import pytest

from flinn.data import Dataset
from flinn.evaluation.peers import DiscreteSINDYc, SINDYc
from flinn.evaluation.peers import stlsq as stlsq_module
from flinn.evaluation.peers.sindyc import _library
from flinn.evaluation.peers.stlsq import compressed_stlsq, triangular_factor
from flinn.generation import simulate_dataset
from flinn.systems import get_system


def _problem(rows: int = 500, columns: int = 12, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(rows, columns)) * rng.uniform(0.1, 10.0, size=columns)
    w = np.where(rng.random((columns, 3)) < 0.4, rng.normal(size=(columns, 3)), 0.0)
    return x, x @ w + 0.01 * rng.normal(size=(rows, 3))


@pytest.mark.parametrize("block", [7, 64, 10_000])
def test_factor_keeps_every_normal_equation(monkeypatch: pytest.MonkeyPatch, block: int) -> None:
    monkeypatch.setattr(stlsq_module, "BLOCK_ROWS", block)
    x, y = _problem()
    r, c = triangular_factor(x, y)
    assert r.shape == (12, 12) and c.shape == (12, 3)
    assert np.allclose(np.tril(r, -1), 0.0)
    assert np.allclose(r.T @ r, x.T @ x, rtol=1e-10, atol=1e-8)
    assert np.allclose(r.T @ c, x.T @ y, rtol=1e-10, atol=1e-8)


def test_factor_drops_non_finite_rows_and_keeps_a_vector_target() -> None:
    x, y = _problem()
    bad_x, bad_y = x.copy(), y[:, 0].copy()
    bad_x[3, 2], bad_y[10] = np.nan, np.inf
    r, c = triangular_factor(bad_x, bad_y)
    keep = np.ones(len(x), dtype=bool)
    keep[[3, 10]] = False
    assert c.shape == (12,)
    assert np.allclose(r.T @ c, x[keep].T @ y[keep, 0], rtol=1e-10, atol=1e-8)


def test_fewer_rows_than_columns_still_fit() -> None:
    x, y = _problem(rows=5, columns=12)
    r, c = triangular_factor(x, y)
    assert r.shape == (5, 12)
    assert np.allclose(r.T @ c, x.T @ y, rtol=1e-10, atol=1e-8)


@pytest.fixture(scope="module")
def ps():  # noqa: ANN201 - the pysindy module; the tests above need no pysindy
    return pytest.importorskip("pysindy")


@pytest.mark.parametrize("threshold", [0.0, 0.3])
def test_compressed_stlsq_equals_pysindys(ps, threshold: float) -> None:  # noqa: ANN001
    x, y = _problem(rows=2000)
    theirs = ps.STLSQ(threshold=threshold, alpha=1e-6).fit(x, y).coef_
    ours = compressed_stlsq(ps, threshold, 1e-6).fit(x, y).coef_
    assert (theirs != 0).sum() < theirs.size or threshold == 0.0
    assert np.array_equal(ours != 0, theirs != 0)
    assert np.allclose(ours, theirs, rtol=1e-8, atol=1e-10)


@pytest.fixture(scope="module")
def c3_data() -> Dataset:
    return simulate_dataset(get_system("c3"), trajectories=6, duration=0.5, rate=200.0, seed=3)


@pytest.mark.parametrize("peer", [SINDYc, DiscreteSINDYc])
def test_fit_equals_pysindys_per_trajectory_fit(
    ps,  # noqa: ANN001
    peer: type[SINDYc],
    c3_data: Dataset,
) -> None:
    """The stacked, compressed fit gives pysindy's own multi-trajectory coefficients.

    Both fits run on one BLAS thread: this library is ill-conditioned enough that a
    multi-threaded OpenBLAS (AVX-512, 2 threads) flips one thresholding decision of either,
    and STLSQ's support then differs by a whole term."""
    from threadpoolctl import threadpool_limits  # scikit-learn's, so pysindy's too

    hp = {"degree": 3, "fourier": 1, "products": True, "threshold": 0.01}
    fitted = peer(grid=[hp])
    library = _library(ps, c3_data.n, 3, 1, True, 1)
    optimizer, dt = ps.STLSQ(threshold=0.01, alpha=1e-6), c3_data.dt
    xs = [np.array(t.x) for t in c3_data]
    us = [np.array(t.u).reshape(-1, 1) for t in c3_data]
    with threadpool_limits(limits=1, user_api="blas"):
        fitted._fit(c3_data, hp)
        if peer.discrete:
            model = ps.DiscreteSINDy(optimizer=optimizer, feature_library=library)
            increments = [(x[1:] - x[:-1]) / dt for x in xs]
            model.fit([x[:-1] for x in xs], t=dt, x_next=increments, u=[u[:-1] for u in us])
        else:
            model = ps.SINDy(optimizer=optimizer, feature_library=library)
            model.fit(xs, t=dt, u=us)
    theirs = model.coefficients()
    assert np.array_equal(fitted.coefficients != 0, theirs != 0)
    assert np.allclose(fitted.coefficients, theirs, rtol=1e-7, atol=1e-9 * np.abs(theirs).max())
