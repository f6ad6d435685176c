"""Fixed affine normalisation from training-data statistics, stored with the model."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..errors import ArgumentError, DataError

__all__ = ["Normalizer"]


class Normalizer(nn.Module):
    """``y = (x - mean) / std`` over the last axis, with exact ``inverse``.

    ``mean`` and ``std`` (shape ``(size,)``) are buffers, so they travel in the
    ``state_dict`` with the learned weights, but they are not trained: :meth:`fit` sets them
    once from training data. Until then they are 0 and 1 (the identity).

    Shapes: ``(..., size) -> (..., size)``.

    Example:
        >>> import torch
        >>> norm = Normalizer(2).fit(torch.tensor([[0.0, 10.0], [2.0, 30.0]]))
        >>> norm(torch.tensor([[1.0, 20.0]]))
        tensor([[0., 0.]])
    """

    mean: Tensor
    std: Tensor

    def __init__(self, size: int) -> None:
        super().__init__()
        if size < 1:
            raise ArgumentError(f"size must be >= 1, got {size}")
        self.size = size
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    @torch.no_grad()
    def fit(self, data: Tensor) -> Normalizer:
        """Set ``mean``/``std`` from ``data`` of shape ``(..., size)``; returns ``self``.

        A (numerically) constant column gets ``std = 1`` so that it is only shifted.
        """
        if data.shape[-1:] != (self.size,) or data.numel() == 0:
            raise DataError(
                f"normalizer data must have shape (..., {self.size}) and be non-empty, "
                f"got {tuple(data.shape)}"
            )
        flat = data.detach().reshape(-1, self.size).to(torch.float64)
        if not torch.isfinite(flat).all():
            raise DataError("normalizer data contains NaN or inf")
        mean = flat.mean(dim=0)
        std = flat.std(dim=0, correction=0)
        std = torch.where(std > 1e-12 * (1.0 + mean.abs()), std, torch.ones_like(std))
        self.mean.copy_(mean.to(self.mean))
        self.std.copy_(std.to(self.std))
        return self

    def forward(self, x: Tensor) -> Tensor:
        """``(x - mean) / std``, ``(..., size) -> (..., size)``."""
        return (x - self.mean) / self.std

    def inverse(self, y: Tensor) -> Tensor:
        """``y * std + mean``, ``(..., size) -> (..., size)``."""
        return y * self.std + self.mean
