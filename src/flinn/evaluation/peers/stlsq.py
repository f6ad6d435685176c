"""pysindy's ``STLSQ`` on a compressed least-squares problem: same coefficients, one pass.

STLSQ (sequentially thresholded ridge regression) only ever solves least-squares problems
``min ||X[:, S] w - y||^2 + alpha ||w||^2`` on column subsets ``S`` of the library matrix X
(N samples by p columns). With the QR factorisation ``[X | Y] = Q [[R, c], [0, d]]`` every
such problem has the same minimiser on ``(R, c)``, a p by p matrix: ``X[:, S]^T X[:, S] =
R[:, S]^T R[:, S]`` and ``X[:, S]^T Y = R[:, S]^T c``, and the column norms agree too. So
STLSQ run on ``(R, c)`` returns the same coefficients as on ``(X, Y)``, while each of its
regressions costs O(p^3) instead of O(N p^2). On C3's paper set (385,000 samples, 670
columns at degree 4 with Fourier products) that is the difference between a minute per fit
and a few seconds.

``R`` is built block by block (a tall-skinny QR), so memory stays at one block of rows.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

__all__ = ["BLOCK_ROWS", "compressed_stlsq", "triangular_factor"]

#: Rows of X folded into the triangular factor at a time.
BLOCK_ROWS = 32768


def triangular_factor(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R, c)`` with ``[X | Y] = Q [[R, c], [0, d]]`` for X (N, p) and Y (N, k) or (N,).

    Rows that are not finite are left out, as pysindy's optimizers drop NaN samples.
    Returns R (min(N, p), p) upper triangular and c (min(N, p), k) (or (min(N, p),)).
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    targets = y.reshape(len(y), -1)
    keep = np.isfinite(x).all(axis=1) & np.isfinite(targets).all(axis=1)
    if not keep.all():
        x, targets = x[keep], targets[keep]
    p = x.shape[1]
    factor = np.zeros((0, p + targets.shape[1]))
    for start in range(0, len(x), BLOCK_ROWS):
        block = np.hstack([x[start : start + BLOCK_ROWS], targets[start : start + BLOCK_ROWS]])
        factor = np.linalg.qr(np.vstack([factor, block]), mode="r")
    rows = min(len(factor), p)
    r, c = factor[:rows, :p], factor[:rows, p:]
    return r, (c[:, 0] if y.ndim == 1 else c)


def compressed_stlsq(ps: Any, threshold: float, alpha: float) -> Any:
    """A ``ps.STLSQ(threshold, alpha)`` that fits on :func:`triangular_factor`'s ``(R, c)``."""
    return _compressed_class(ps)(threshold=threshold, alpha=alpha)


@functools.cache
def _compressed_class(ps: Any) -> type:
    class CompressedSTLSQ(ps.STLSQ):  # type: ignore[misc, name-defined]
        """``STLSQ`` fitted on the triangular factor of ``[X | y]`` (see the module)."""

        def fit(self, x_: Any, y: Any, sample_weight: Any = None, **reduce_kws: Any) -> Any:
            if sample_weight is not None:
                raise NotImplementedError("CompressedSTLSQ does not take sample weights")
            r, c = triangular_factor(x_, y)
            return super().fit(r, c, **reduce_kws)

    return CompressedSTLSQ
