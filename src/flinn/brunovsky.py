"""The Brunovsky canonical form: the chain of integrators every linearization aims at."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .errors import ArgumentError

__all__ = ["brunovsky", "brunovsky_zoh"]


def brunovsky(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous Brunovsky pair: ``A`` (n, n) shifts the chain, ``B`` (n, 1) drives ``z_n``.

    Example:
        >>> A, B = brunovsky(3)
        >>> A.tolist(), B.ravel().tolist()
        ([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], [0.0, 0.0, 1.0])
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ArgumentError(f"n must be an integer >= 1, got {n!r}")
    a = np.eye(n, k=1)
    b = np.zeros((n, 1))
    b[-1, 0] = 1.0
    return a, b


def brunovsky_zoh(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of the Brunovsky chain at period ``dt`` (s).

    Returns float64 ``(A_d, B_d)`` of shapes ``(n, n)`` and ``(n, 1)``, from ``expm`` of the
    augmented matrix ``[[A_c, B_c], [0, 0]] dt``. Entries are ``A_d[i, j] = dt^(j-i) / (j-i)!``
    and ``B_d[i] = dt^(n-i) / (n-i)!`` (0-based ``i``): they span ``n`` powers of ``dt``.
    """
    a, b = brunovsky(n)
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n:] = a, b
    e = scipy.linalg.expm(aug * dt)
    return e[:n, :n], e[:n, n:]
