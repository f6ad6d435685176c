"""An invertible input gain ``beta(x)`` (m x m) from free network outputs: ``beta = P L D U``.

The multi-input generalisation of the paper's ``p(a) = sgn(a) max(|a|, eps1)``: a network
gives ``m^2`` free numbers per state; ``m`` of them become the diagonal
``D = diag(p(d_i))``, the rest the strictly lower part of a unit lower-triangular ``L`` and
the strictly upper part of a unit upper-triangular ``U``. Then ``det beta = +-prod p(d_i)``
and ``|det beta| >= eps1^m`` whatever the network says, and ``beta^{-1} w`` is two
triangular solves and a division, exact up to round-off (no general matrix inverse).

Without a permutation (the default), ``L D U`` reaches exactly the matrices whose leading
principal minors are all nonzero, a dense open set that contains every matrix near the
identity (where a gain network starts); a fixed permutation ``P`` moves that set elsewhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ..errors import ArgumentError, DataError

__all__ = ["GainFactors", "InvertibleGain", "signed_floor"]


def signed_floor(a: Tensor, eps: float) -> Tensor:
    """The paper's ``p(a) = sgn(a) max(|a|, eps)`` with ``sgn(0) = +1``, so ``|p| >= eps``,
    elementwise, any shape: the floor on beta of one input and on the diagonal of ``m``."""
    floor = torch.full_like(a, eps)
    return torch.where(a.abs() >= eps, a, torch.where(a >= 0, floor, -floor))


@dataclass(frozen=True)
class GainFactors:
    """``beta = P L D U`` for a batch, as its factors.

    Attributes:
        lower: unit lower-triangular ``L``, (..., m, m).
        diagonal: the floored diagonal ``p(d)``, (..., m), ``|p(d_i)| >= eps1``.
        upper: unit upper-triangular ``U``, (..., m, m).
        permutation: row order of ``P`` (``P[i, permutation[i]] = 1``), (m,) long, or None
            for the identity.
    """

    lower: Tensor
    diagonal: Tensor
    upper: Tensor
    permutation: Tensor | None = None

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.diagonal.shape[-1]

    def matrix(self) -> Tensor:
        """``beta = P L D U``, (..., m, m)."""
        beta = (self.lower * self.diagonal.unsqueeze(-2)) @ self.upper
        if self.permutation is not None:
            beta = beta[..., self.permutation, :]
        return beta

    def apply(self, v: Tensor) -> Tensor:
        """``beta v`` for ``v`` (..., m), shape (..., m)."""
        return (self.matrix() @ v.unsqueeze(-1)).squeeze(-1)

    def solve(self, w: Tensor) -> Tensor:
        """``beta^{-1} w`` for ``w`` (..., m), shape (..., m): ``U^{-1} D^{-1} L^{-1} P^T w``."""
        if w.shape[-1:] != (self.m,):
            raise DataError(f"w must have shape (..., {self.m}), got {tuple(w.shape)}")
        return self._solve_columns(w.unsqueeze(-1)).squeeze(-1)

    def inverse(self) -> Tensor:
        """``beta^{-1}``, (..., m, m), by the same triangular solves as :meth:`solve`."""
        eye = torch.eye(self.m, dtype=self.diagonal.dtype, device=self.diagonal.device)
        return self._solve_columns(eye)

    def _solve_columns(self, rhs: Tensor) -> Tensor:
        """``beta^{-1} rhs`` for right-hand sides as columns, (..., m, k) -> (..., m, k)."""
        if self.permutation is not None:
            # beta = P (L D U) with beta[i] = (L D U)[perm[i]]: P^T w is w[argsort(perm)].
            rhs = rhs[..., torch.argsort(self.permutation), :]
        m, k = self.m, rhs.shape[-1]
        shape = torch.broadcast_shapes(self.lower.shape[:-2], rhs.shape[:-2])
        lower = self.lower.expand(*shape, m, m)
        upper = self.upper.expand(*shape, m, m)
        y = torch.linalg.solve_triangular(
            lower, rhs.expand(*shape, m, k), upper=False, unitriangular=True
        )
        y = y / self.diagonal.expand(*shape, m).unsqueeze(-1)
        return torch.linalg.solve_triangular(upper, y, upper=True, unitriangular=True)

    def det(self) -> Tensor:
        """``det beta = sgn(P) prod p(d_i)``, (...), exact up to the product's round-off."""
        det = self.diagonal.prod(dim=-1)
        if self.permutation is not None and _parity(self.permutation) == 1:
            det = -det
        return det


def _parity(perm: Tensor) -> int:
    """0 for an even permutation, 1 for an odd one."""
    seen, parity = [False] * len(perm), 0
    order = perm.tolist()
    for start in range(len(order)):
        length, i = 0, start
        while not seen[i]:
            seen[i], i, length = True, order[i], length + 1
        if length:
            parity ^= (length - 1) & 1
    return parity


class InvertibleGain(nn.Module):
    """Map raw network outputs ``(..., m^2)`` to an invertible ``beta`` (..., m, m).

    Layout of the last axis of ``raw``: ``raw[..., :m]`` is ``d`` (the diagonal before the
    floor ``p``); then the ``m (m - 1) / 2`` strictly-lower entries of ``L`` in row-major
    order (``(1, 0), (2, 0), (2, 1), ...``), then the strictly-upper entries of ``U`` in
    row-major order (``(0, 1), (0, 2), ..., (1, 2), ...``). For ``m = 1`` this is
    ``beta = [[p(raw)]]``, the paper's ``p(a)`` bit for bit. The module has no parameters.

    Args:
        m: input dimension.
        eps1: floor on ``|D_ii|``, so ``|det beta| >= eps1^m``.
        permutation: a fixed row permutation ``P`` (``beta[i] = (L D U)[permutation[i]]``),
            default the identity.

    Example:
        >>> gain = InvertibleGain(2, eps1=1e-3)
        >>> raw = torch.tensor([[2.0, 0.5, 0.5, -1.0]], dtype=torch.float64)  # d, l10, u01
        >>> gain(raw)
        tensor([[[ 2.0000, -2.0000],
                 [ 1.0000, -0.5000]]], dtype=torch.float64)
        >>> gain.solve(raw, torch.tensor([[1.0, 0.0]], dtype=torch.float64))
        tensor([[-0.5000, -1.0000]], dtype=torch.float64)
        >>> gain.factors(raw).det()  # 2 * 0.5
        tensor([1.], dtype=torch.float64)
    """

    def __init__(self, m: int, eps1: float = 1e-3, permutation: Sequence[int] | None = None):
        super().__init__()
        if isinstance(m, bool) or not isinstance(m, int) or m < 1:
            raise ArgumentError(f"m must be a positive integer, got {m!r}")
        if isinstance(eps1, bool) or not (isinstance(eps1, (int, float)) and 0 < eps1 < 1e300):
            raise ArgumentError(f"eps1 must be a positive number, got {eps1!r}")
        self.m = m
        self.eps1 = float(eps1)
        # Row-major strict lower and strict upper positions: the layout of ``raw``.
        for name, (rows, cols) in (
            ("_lower_at", torch.tril_indices(m, m, offset=-1)),
            ("_upper_at", torch.triu_indices(m, m, offset=1)),
        ):
            self.register_buffer(name, torch.stack([rows, cols]), persistent=False)
        self.permutation: Tensor | None = None
        if permutation is not None:
            perm = [int(p) for p in permutation]
            if sorted(perm) != list(range(m)):
                raise ArgumentError(f"permutation must order 0..{m - 1}, got {list(permutation)}")
            if perm != list(range(m)):
                self.permutation = torch.tensor(perm, dtype=torch.long)

    @property
    def raw_size(self) -> int:
        """Network outputs per state: ``m^2``."""
        return self.m * self.m

    def extra_repr(self) -> str:
        perm = "" if self.permutation is None else f", permutation={self.permutation.tolist()}"
        return f"m={self.m}, eps1={self.eps1:g}{perm}"

    def factors(self, raw: Tensor) -> GainFactors:
        """``P, L, p(d), U`` for raw outputs (..., m^2)."""
        if raw.shape[-1:] != (self.raw_size,):
            raise DataError(f"raw must have shape (..., {self.raw_size}), got {tuple(raw.shape)}")
        m, k = self.m, self.m * (self.m - 1) // 2
        diagonal = signed_floor(raw[..., :m], self.eps1)
        batch = raw.shape[:-1]
        at = torch.arange(m, device=raw.device)
        lower = raw.new_zeros(*batch, m, m)
        lower[..., at, at] = 1.0
        upper = lower.clone()
        lower[..., self._lower_at[0], self._lower_at[1]] = raw[..., m : m + k]
        upper[..., self._upper_at[0], self._upper_at[1]] = raw[..., m + k :]
        return GainFactors(lower, diagonal, upper, self.permutation)

    def forward(self, raw: Tensor) -> Tensor:
        """``beta`` (..., m, m) for raw outputs (..., m^2)."""
        return self.factors(raw).matrix()

    def apply(self, raw: Tensor, v: Tensor) -> Tensor:
        """``beta v`` (..., m) for raw outputs (..., m^2) and ``v`` (..., m)."""
        return self.factors(raw).apply(v)

    def solve(self, raw: Tensor, w: Tensor) -> Tensor:
        """``beta^{-1} w`` (..., m) for raw outputs (..., m^2) and ``w`` (..., m)."""
        return self.factors(raw).solve(w)

    def inverse(self, raw: Tensor) -> Tensor:
        """``beta^{-1}`` (..., m, m) for raw outputs (..., m^2)."""
        return self.factors(raw).inverse()
