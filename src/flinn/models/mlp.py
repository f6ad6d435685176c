"""A fully connected network with SiLU activations, the building block of every learned map."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from torch import Tensor, nn

from ..errors import ArgumentError

__all__ = ["MLP"]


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
        """``(..., in_features) -> (..., out_features)``."""
        return self.net(x)
