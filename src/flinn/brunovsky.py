"""The Brunovsky canonical form: the chain of integrators every linearization aims at."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import scipy.linalg

from .errors import ArgumentError

__all__ = [
    "block_brunovsky",
    "block_brunovsky_zoh",
    "brunovsky",
    "brunovsky_zoh",
    "controllability_indices",
]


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


# -- several inputs: one chain per input ------------------------------------------------------


def _check_indices(indices: Sequence[int], n: int | None) -> tuple[int, ...]:
    """``indices`` as a tuple of positive python ints (summing to ``n`` where given)."""
    if isinstance(indices, (str, bytes)) or not isinstance(indices, (Sequence, np.ndarray)):
        raise ArgumentError(f"indices must be a sequence of positive integers, got {indices!r}")
    out = []
    for k in indices:
        if isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ArgumentError(f"indices must be positive integers, got {list(indices)!r}")
        out.append(int(k))
    if not out:
        raise ArgumentError("indices must hold at least one chain length")
    if n is not None and sum(out) != n:
        raise ArgumentError(f"indices {tuple(out)} sum to {sum(out)}, not to n = {n}")
    return tuple(out)


def block_brunovsky(indices: Sequence[int], n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Continuous block Brunovsky pair for controllability indices ``(k_1, ..., k_m)``.

    ``A_c`` (n, n), ``n = sum(k_i)``, is block diagonal with one shift chain of length ``k_i``
    per input; ``B_c`` (n, m) drives the last state of chain ``i`` with input ``i``. Chain ``i``
    occupies states ``k_1 + ... + k_{i-1}`` to ``k_1 + ... + k_i - 1`` (0-based). For
    ``indices = (n,)`` this is exactly :func:`brunovsky`. ``n``, where given, must equal
    ``sum(indices)``.

    Example:
        >>> A, B = block_brunovsky((2, 1))
        >>> A.tolist(), B.tolist()
        ([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    """
    ks = _check_indices(indices, n)
    size = sum(ks)
    a = np.zeros((size, size))
    b = np.zeros((size, len(ks)))
    start = 0
    for i, k in enumerate(ks):
        a[start : start + k, start : start + k] = np.eye(k, k=1)
        b[start + k - 1, i] = 1.0
        start += k
    return a, b


def block_brunovsky_zoh(
    indices: Sequence[int], dt: float, n: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of :func:`block_brunovsky` at period ``dt`` (s).

    Returns float64 ``(A_d, B_d)`` of shapes ``(n, n)`` and ``(n, m)`` from ``expm`` of the
    augmented matrix ``[[A_c, B_c], [0, 0]] dt`` ((n + m) square); each chain is the
    single-chain result of :func:`brunovsky_zoh`, which it equals exactly for ``(n,)``.
    """
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)):
        raise ArgumentError(f"dt must be a positive sampling period in seconds, got {dt!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ArgumentError(f"dt must be a positive sampling period in seconds, got {dt!r}")
    a, b = block_brunovsky(indices, n)
    size, m = b.shape
    aug = np.zeros((size + m, size + m))
    aug[:size, :size], aug[:size, size:] = a, b
    e = scipy.linalg.expm(aug * dt)
    return e[:size, :size], e[:size, size:]


def controllability_indices(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> tuple[int, ...]:
    """Controllability indices ``(kappa_1, ..., kappa_m)`` of the pair ``(A (n, n), B (n, m))``.

    The rule of Brunovsky (1970) and Luenberger (1967), as in Chen, *Linear System Theory and
    Design*, sec. 6.2.1, and Kailath, *Linear Systems*, sec. 6.4.6: scan the columns of the
    controllability matrix in the order ``b_1, ..., b_m, A b_1, ..., A b_m, A^2 b_1, ...`` and
    keep each column that is linearly independent of the columns kept before it;
    ``kappa_j`` is the number of kept columns ``A^k b_j``. So ``#{j : kappa_j >= k}`` is the
    rank increment ``rank[B, ..., A^{k-1} B] - rank[B, ..., A^{k-2} B]``, the sorted indices
    are the feedback-invariant Kronecker indices, and ``sum(kappa) = rank`` of the
    controllability matrix, ``n`` exactly when the pair is controllable (check it: this
    function does not raise for an uncontrollable pair).

    A column counts as independent when its distance to the span of the kept columns exceeds
    ``tol`` times the size it could have: ``|b_j|`` for ``b_j``, ``|A|_2 |A^{k-1} b_j|`` for
    ``A^k b_j`` (so ``tol`` is relative, independent of units, and a power that is zero but for
    round-off counts as zero).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if b.ndim == 1:
        b = b.reshape(-1, 1)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] < 1:
        raise ArgumentError(f"A must be a square (n, n) matrix, got shape {a.shape}")
    if b.ndim != 2 or b.shape[0] != a.shape[0] or b.shape[1] < 1:
        raise ArgumentError(f"B must have shape ({a.shape[0]}, m), got {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ArgumentError("A and B must be finite")
    if isinstance(tol, bool) or not (
        isinstance(tol, (int, float)) and math.isfinite(tol) and 0 < tol < 1
    ):
        raise ArgumentError(f"tol must be in (0, 1), got {tol!r}")
    n, m = b.shape
    a_norm = float(np.linalg.norm(a, 2))
    basis = np.zeros((n, 0))
    kappa = [0] * m
    # Per input, A^k b_j divided by |A^{k-1} b_j| (b_j itself for k = 0), and that bound.
    columns = {j: (b[:, j], float(np.linalg.norm(b[:, j]))) for j in range(m)}
    for _ in range(n):
        still = {}
        for j, (c, bound) in columns.items():
            r = c
            for _ in range(2):  # Gram-Schmidt twice: orthogonal to round-off
                r = r - basis @ (basis.T @ r)
            size = float(np.linalg.norm(r))
            if bound > 0 and size > tol * bound:
                basis = np.column_stack([basis, r / size])
                kappa[j] += 1
                norm = float(np.linalg.norm(c))
                still[j] = (a @ (c / norm), a_norm)
        # Once A^k b_j depends on the kept columns, so does every A^{k+i} b_j: drop input j.
        columns = still
        if not columns or basis.shape[1] == n:
            break
    return tuple(kappa)
