"""A fully connected network with SiLU activations, the building block of every learned map."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn

from ..errors import ArgumentError

__all__ = ["MLP"]

#: Rows of one pass through the layers. A (25,600 x 64) float32 activation (a training batch
#: of 256 windows of 100 steps) is 6.5 MB and leaves the caches between layers; in blocks
#: of 4,096 rows each layer's output is still cached when the next reads it. Rows are
#: independent, so the output is bit-identical; forward + backward of a default-width MLP on
#: 25,600 rows measured 1.37x faster (the training step 1.25x; benchmarks/RESULTS.md).
CHUNK_ROWS = 4096


class MLP(nn.Module):
    """Fully connected layers with an activation between them (none after the last).

    Args:
        in_features: input width (>= 1).
        out_features: output width (>= 1).
        hidden: widths of the hidden layers; ``()`` gives a single affine layer.
        activation: factory of the activation module placed after each hidden layer
            (the paper uses SiLU, ``a / (1 + exp(-a))``).

    Shapes: ``(..., in_features) -> (..., out_features)``. Weights use PyTorch's default
    (uniform) initialisation, as in the paper.

    Example:
        >>> import torch
        >>> MLP(3, 2, hidden=(8, 8))(torch.zeros(5, 3)).shape
        torch.Size([5, 2])
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        hidden: Sequence[int] = (64, 64),
        activation: Callable[[], nn.Module] = nn.SiLU,
    ) -> None:
        super().__init__()
        if in_features < 1 or out_features < 1:
            raise ArgumentError(
                f"MLP widths must be >= 1, got in={in_features}, out={out_features}"
            )
        widths = [in_features, *(int(h) for h in hidden), out_features]
        if min(widths) < 1:
            raise ArgumentError(f"hidden widths must be >= 1, got {tuple(hidden)}")
        layers: list[nn.Module] = []
        for k, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
            layers.append(nn.Linear(a, b))
            if k < len(widths) - 2:
                layers.append(activation())
        self.net = nn.Sequential(*layers)
        self.in_features = in_features
        self.out_features = out_features

    def forward(self, x: Tensor) -> Tensor:
        """``(..., in_features) -> (..., out_features)``, in blocks of :data:`CHUNK_ROWS` rows."""
        rows = x.numel() // max(x.shape[-1], 1)
        if rows <= CHUNK_ROWS:
            return self.net(x)
        flat = x.reshape(rows, x.shape[-1])
        out = torch.cat([self.net(part) for part in flat.split(CHUNK_ROWS)])
        return out.reshape(*x.shape[:-1], self.out_features)
