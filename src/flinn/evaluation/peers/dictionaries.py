"""Lifting dictionaries for EDMDc: polynomials or Gaussian radial basis functions of x.

Both work on the standardized state ``s = (x - mean) / std`` (training statistics), so that a
degree-4 monomial of a state near 10 does not swamp the least-squares problem, and both start
with ``s`` itself and end with the constant 1: ``psi(x) = [s, features..., 1]``. The state is
read back linearly from the first n entries, as pykoopman does with ``include_state=True``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ...errors import ArgumentError

__all__ = ["Dictionary", "monomial_powers", "polynomial_dictionary", "rbf_dictionary"]


def monomial_powers(n: int, degree: int) -> np.ndarray:
    """Exponents (m, n) of every monomial of n variables with total degree 2..degree.

    Degree 1 (the state itself) and 0 (the constant) are not included: a dictionary adds them.

    Example:
        >>> monomial_powers(2, 2).tolist()
        [[2, 0], [1, 1], [0, 2]]
    """
    rows = []
    for d in range(2, degree + 1):
        for combo in itertools.combinations_with_replacement(range(n), d):
            rows.append(np.bincount(combo, minlength=n))
    return np.array(rows, dtype=np.int64).reshape(-1, n)


@dataclass(frozen=True)
class Dictionary:
    """``psi(x) = [s, features(s), 1]`` with ``s = (x - mean) / std``.

    Attributes:
        kind: "poly" or "rbf".
        mean, std: (n,) standardization of the state, from the training data.
        powers: (m, n) monomial exponents (poly), else None.
        centers: (m, n) RBF centers in standardized coordinates (rbf), else None.
        width: RBF width in standardized units: features are ``exp(-|s - c|^2 / width^2)``.
    """

    kind: str
    mean: np.ndarray
    std: np.ndarray
    powers: np.ndarray | None = None
    centers: np.ndarray | None = None
    width: float = 1.0

    @property
    def n(self) -> int:
        """State dimension."""
        return len(self.mean)

    @property
    def size(self) -> int:
        """Length of ``psi(x)``."""
        extra = self.powers if self.kind == "poly" else self.centers
        return self.n + len(extra) + 1

    def lift(self, x: Tensor) -> Tensor:
        """``psi(x)`` for states (batch, n), float64 (batch, size)."""
        s = (x - torch.from_numpy(self.mean)) / torch.from_numpy(self.std)
        if self.kind == "poly":
            feats = s.unsqueeze(1).pow(torch.from_numpy(self.powers)).prod(dim=-1)
        else:
            c = torch.from_numpy(self.centers)
            # |s - c|^2 = |s|^2 - 2 s.c + |c|^2: one matrix product, no (batch, m, n) tensor.
            d2 = (s.square().sum(1, keepdim=True) - 2.0 * s @ c.T + c.square().sum(1)).clamp_min(0)
            feats = torch.exp(-d2 / self.width**2)
        return torch.cat([s, feats, torch.ones_like(s[:, :1])], dim=1)

    def read(self, psi: Tensor) -> Tensor:
        """The state (batch, n) from lifted vectors (batch, size): ``mean + std * s``."""
        return psi[:, : self.n] * torch.from_numpy(self.std) + torch.from_numpy(self.mean)


def _standardization(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    std = x.std(axis=0)
    return x.mean(axis=0), np.where(std > 0, std, 1.0)


def polynomial_dictionary(x: np.ndarray, degree: int) -> Dictionary:
    """Monomials of the standardized state up to ``degree`` (>= 1), from samples x (M, n)."""
    if isinstance(degree, bool) or not isinstance(degree, int) or degree < 1:
        raise ArgumentError(f"degree must be a positive integer, got {degree!r}")
    mean, std = _standardization(x)
    return Dictionary("poly", mean, std, powers=monomial_powers(x.shape[1], degree))


def rbf_dictionary(x: np.ndarray, centers: int, width: float, seed: int = 0) -> Dictionary:
    """Gaussian RBFs centred on ``centers`` training samples drawn at random (``seed``)."""
    if isinstance(centers, bool) or not isinstance(centers, int) or centers < 1:
        raise ArgumentError(f"centers must be a positive integer, got {centers!r}")
    if not (np.isfinite(width) and width > 0):
        raise ArgumentError(f"width must be a positive number, got {width!r}")
    mean, std = _standardization(x)
    rng = np.random.default_rng(seed)
    rows = rng.choice(len(x), size=min(centers, len(x)), replace=False)
    chosen = (x[np.sort(rows)] - mean) / std
    return Dictionary("rbf", mean, std, centers=chosen, width=float(width))
