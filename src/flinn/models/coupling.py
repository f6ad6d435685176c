"""The paper's coordinate-wise coupling (section III.C) and the invertible map phi built from it."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ..errors import ArgumentError
from .linear import InvertibleLinear
from .mlp import MLP

__all__ = ["CoordinateCoupling", "InvertibleMap"]


class CoordinateCoupling(nn.Module):
    """One block of the paper's extended INN: every coordinate is updated in turn.

    For ``i = 1..n`` in order::

        x_i <- x_i * exp(s_i(others_i)) + t_i(others_i),

    where ``others_i`` are all coordinates except the i-th, those before i already updated
    (exactly the paper's equations: ``z_2 = x_2 exp(s_2(x_3..x_n, z_1)) + t_2(...)``). The
    inverse undoes the updates in reverse order, each exactly, because ``others_i`` holds the
    same values at the moment coordinate i is undone as when it was updated.

    ``s_i`` and ``t_i`` share one network per coordinate (``n - 1`` inputs, 2 outputs), which
    halves the sequential network calls; ``s_i = s_bound * tanh(raw / s_bound)`` is bounded
    (the paper bounds ``s`` to stabilise ``exp``) with slope 1 at 0 whatever the bound. For
    ``n = 1`` there are no other coordinates and ``(s_1, t_1)`` are learned constants.

    Args:
        n: state dimension.
        hidden: hidden widths of each ``(s_i, t_i)`` network.
        s_bound: ``|s_i| < s_bound``; each block scales a coordinate by at most
            ``exp(s_bound)``.

    Shapes: ``(..., n) -> (..., n)``.
    """

    def __init__(self, n: int, hidden: Sequence[int] = (64, 64), s_bound: float = 1.0) -> None:
        super().__init__()
        if n < 1:
            raise ArgumentError(f"n must be >= 1, got {n}")
        if not s_bound > 0:
            raise ArgumentError(f"s_bound must be > 0, got {s_bound}")
        self.n = n
        self.s_bound = float(s_bound)
        if n == 1:
            self.constants = nn.Parameter(torch.zeros(2))
            self.nets = nn.ModuleList()
        else:
            self.nets = nn.ModuleList(MLP(n - 1, 2, hidden) for _ in range(n))

    def _scale_shift(self, i: int, cols: list[Tensor]) -> tuple[Tensor, Tensor]:
        """``(s_i, t_i)`` of shape ``(...)`` from the current columns other than ``i``."""
        if self.n == 1:
            raw = self.constants.expand(*cols[0].shape, 2)
        else:
            raw = self.nets[i](torch.stack(cols[:i] + cols[i + 1 :], dim=-1))
        s = self.s_bound * torch.tanh(raw[..., 0] / self.s_bound)
        return s, raw[..., 1]

    def forward(self, x: Tensor) -> Tensor:
        """``z = block(x)``, shapes ``(..., n) -> (..., n)``."""
        return self.forward_with_log_det(x)[0]

    def forward_with_log_det(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(z, log|det dz/dx|)``, shapes ``(..., n)`` and ``(...)``; log-det = ``sum s_i``."""
        cols = list(x.unbind(-1))
        log_det = torch.zeros_like(cols[0])
        for i in range(self.n):
            s, t = self._scale_shift(i, cols)
            cols[i] = cols[i] * torch.exp(s) + t
            log_det = log_det + s
        return torch.stack(cols, dim=-1), log_det

    def inverse(self, z: Tensor) -> Tensor:
        """``x = block^{-1}(z)``, exact; shapes ``(..., n) -> (..., n)``."""
        cols = list(z.unbind(-1))
        for i in reversed(range(self.n)):
            s, t = self._scale_shift(i, cols)
            cols[i] = (cols[i] - t) * torch.exp(-s)
        return torch.stack(cols, dim=-1)

    def log_abs_det_jacobian(self, x: Tensor) -> Tensor:
        """``log|det d block(x) / dx|`` of shape ``(...)`` (the sum of the ``s_i``)."""
        return self.forward_with_log_det(x)[1]


class InvertibleMap(nn.Module):
    """The learned change of coordinates: stacked coupling blocks, then ``W z + b``.

    ``z_bar = W c_k(...c_1(x)) + b`` where the ``c_j`` are :class:`CoordinateCoupling`
    blocks and the final layer (the paper's learnable scaling that lets bounded ``s`` reach
    large values) is an :class:`InvertibleLinear`, invertible for every parameter value.

    Args:
        n: state dimension.
        blocks: number of coupling blocks (>= 1; the paper finds one usually enough).
        hidden: hidden widths of every ``(s_i, t_i)`` network.
        s_bound: bound on every ``|s_i|``.

    Shapes: ``forward`` and ``inverse`` map ``(..., n) -> (..., n)``.

    Example:
        >>> import torch
        >>> phi = InvertibleMap(3, blocks=2, hidden=(8,)).double()
        >>> x = torch.randn(4, 3, dtype=torch.float64)
        >>> bool(torch.allclose(phi.inverse(phi(x)), x, atol=1e-12))
        True
    """

    def __init__(
        self, n: int, blocks: int = 1, hidden: Sequence[int] = (64, 64), s_bound: float = 1.0
    ) -> None:
        super().__init__()
        if blocks < 1:
            raise ArgumentError(f"blocks must be >= 1, got {blocks}")
        self.n = n
        self.blocks = nn.ModuleList(CoordinateCoupling(n, hidden, s_bound) for _ in range(blocks))
        self.linear = InvertibleLinear(n)

    def forward(self, x: Tensor) -> Tensor:
        """``z_bar = phi(x)``, ``(..., n) -> (..., n)``."""
        for block in self.blocks:
            x = block(x)
        return self.linear(x)

    def inverse(self, z: Tensor) -> Tensor:
        """``x = phi^{-1}(z_bar)``, exact up to rounding; ``(..., n) -> (..., n)``."""
        z = self.linear.inverse(z)
        for block in reversed(self.blocks):
            z = block.inverse(z)
        return z

    def log_abs_det_jacobian(self, x: Tensor) -> Tensor:
        """``log|det d phi(x) / dx|`` of shape ``(...)``."""
        total = torch.zeros_like(x[..., 0])
        for block in self.blocks:
            x, log_det = block.forward_with_log_det(x)
            total = total + log_det
        return total + self.linear.log_abs_det()
