"""The control-affine system interface ``x' = f(x) + G(x) u`` with m inputs (m = 1: ``g``)."""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from ..errors import ArgumentError

__all__ = ["ControlAffineSystem", "ExperimentDefaults", "FunctionSystem"]


@dataclass(frozen=True)
class ExperimentDefaults:
    """How the paper (or a user) generates training data for one system.

    Attributes:
        trajectories: number of training trajectories.
        duration: length of each trajectory, seconds.
        rate: sampling rate, Hz (the sampling period is ``1 / rate`` seconds).
        state_weights: per-state weights of the trajectory loss L1 (length n).
    """

    trajectories: int
    duration: float
    rate: float
    state_weights: tuple[float, ...] | None = None

    @property
    def dt(self) -> float:
        """Sampling period, seconds."""
        return 1.0 / self.rate


Box = tuple[tuple[float, ...], tuple[float, ...]]


class ControlAffineSystem(abc.ABC):
    """A control-affine system with ``m`` inputs, ``x' = f(x) + G(x) u``.

    Conventions used everywhere in flinn:
        * states are batched, ``x`` of shape ``(batch, n)``; inputs ``u`` of shape
          ``(batch, m)`` (for ``m = 1`` also the public ``(batch,)``);
        * ``f(x)`` is ``(batch, n)`` and ``G(x)`` is ``(batch, n, m)`` (column ``j`` is the
          input vector field ``g_j``), both with the dtype and device of ``x`` and written
          with differentiable torch operations, so that Lie derivatives can be taken by
          automatic differentiation;
        * a single-input system defines ``g(x)`` of shape ``(batch, n)`` instead of ``G``
          (``G = g[..., None]``); a system with several inputs defines ``G`` and sets
          :attr:`input_names`.

    Subclasses are frozen dataclasses whose fields are the physical parameters, so that a
    slightly wrong model is the same class with other numbers (``dataclasses.replace``).
    """

    #: Registry name (``"c1"``); empty for anonymous user systems.
    name: ClassVar[str] = ""
    #: One name per state, e.g. ``("x1", "x2")``.
    state_names: ClassVar[tuple[str, ...]] = ()
    #: One unit per state, used on plot axes ("" when dimensionless).
    state_units: ClassVar[tuple[str, ...]] = ()
    #: One name and one unit per input; the default is one input ``u``.
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    input_units: ClassVar[tuple[str, ...]] = ("",)
    #: False where f or G is not continuously differentiable (e.g. Coulomb friction):
    #: adaptive integrators then need care, and integration accuracy is limited.
    smooth: ClassVar[bool] = True
    #: Box from which initial states are drawn uniformly: (low, high), each of length n.
    initial_box: ClassVar[Box] = ((), ())
    #: ``(low, high)``, each of length m, input units: the scale of the excitation, per
    #: input. :func:`flinn.simulate.multi_sine_input` maps the paper's multi-sine ``s_j(t)``
    #: to ``u_j = centre_j + half_width_j s_j(t)``: one unit of the excitation, not a bound.
    input_box: ClassVar[Box] = ((-1.0,), (1.0,))
    #: The index of the first state of each chain: the outputs whose vector relative degree
    #: is :attr:`indices` (:mod:`flinn.analytic`'s default outputs).
    output_states: ClassVar[tuple[int, ...]] = (0,)
    #: The paper's data-generation settings for this system, where it has them.
    paper: ClassVar[ExperimentDefaults | None] = None

    @property
    def n(self) -> int:
        """State dimension."""
        return len(self.state_names)

    @property
    def m(self) -> int:
        """Input dimension."""
        return len(self.input_names)

    @property
    def indices(self) -> tuple[int, ...]:
        """Controllability indices ``(k_1, ..., k_m)`` of the linearization, summing to n (the
        block Brunovsky target); one chain ``(n,)`` for a single-input system."""
        return (self.n,)

    @abc.abstractmethod
    def f(self, x: Tensor) -> Tensor:
        """Drift vector field, ``(batch, n) -> (batch, n)``."""

    def g(self, x: Tensor) -> Tensor:
        """The input vector field of a single-input system, ``(batch, n) -> (batch, n)``."""
        if self.m != 1:
            label = self.name or type(self).__name__
            raise ArgumentError(f"{label} has {self.m} inputs: use G(x), not g(x)")
        return self.G(x)[..., 0]

    def G(self, x: Tensor) -> Tensor:
        """Input vector fields as columns, ``(batch, n) -> (batch, n, m)``."""
        if type(self).g is ControlAffineSystem.g:
            raise NotImplementedError(f"{type(self).__name__} defines neither g(x) nor G(x)")
        return self.g(x).unsqueeze(-1)

    def dynamics(self, x: Tensor, u: Tensor) -> Tensor:
        """``f(x) + G(x) u``, (batch, n), for ``x`` (batch, n) and ``u`` (batch, m) (or
        (batch,) for m = 1)."""
        if u.ndim == 1 and self.m == 1 and u.shape[0] == x.shape[0]:
            u = u.unsqueeze(-1)
        if u.ndim != 2 or u.shape[1] != self.m or u.shape[0] != x.shape[0]:
            raise ArgumentError(
                f"u must have shape ({x.shape[0]}, {self.m}) for states {tuple(x.shape)}, "
                f"got {tuple(u.shape)}"
            )
        gx = self.G(x)
        if u.dtype != gx.dtype:  # promote as an elementwise product would
            dtype = torch.promote_types(u.dtype, gx.dtype)
            gx, u = gx.to(dtype), u.to(dtype)
        return self.f(x) + (gx @ u.unsqueeze(-1)).squeeze(-1)

    def sample_initial_states(
        self, count: int, generator: torch.Generator, dtype: torch.dtype = torch.float64
    ) -> Tensor:
        """Draw ``count`` initial states uniformly from :attr:`initial_box`, shape (count, n)."""
        low = torch.tensor(self.initial_box[0], dtype=dtype)
        high = torch.tensor(self.initial_box[1], dtype=dtype)
        r = torch.rand(count, self.n, generator=generator, dtype=dtype)
        return low + (high - low) * r

    def describe(self) -> str:
        """One line naming the system and its parameters."""
        return repr(self)


class FunctionSystem(ControlAffineSystem):
    """A user system from two batched functions and a dimension.

    Example:
        >>> import torch
        >>> def f(x):  # a pendulum: x1' = x2, x2' = -sin(x1) + u
        ...     return torch.stack([x[:, 1], -torch.sin(x[:, 0])], dim=1)
        >>> def g(x):
        ...     return torch.stack([torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])], dim=1)
        >>> pendulum = FunctionSystem(f, g, dim=2, name="pendulum")
        >>> pendulum.dynamics(torch.zeros(3, 2), torch.ones(3)).shape
        torch.Size([3, 2])
    """

    def __init__(
        self,
        f: Callable[[Tensor], Tensor],
        g: Callable[[Tensor], Tensor],
        dim: int,
        names: Sequence[str] | None = None,
        box: tuple[Sequence[float], Sequence[float]] | None = None,
        name: str = "custom",
        smooth: bool = True,
    ) -> None:
        if dim < 1:
            raise ArgumentError(f"dim must be a positive state dimension, got {dim}")
        names = tuple(names) if names is not None else tuple(f"x{i + 1}" for i in range(dim))
        if len(names) != dim:
            raise ArgumentError(f"names has {len(names)} entries but dim is {dim}")
        if box is None:
            box = ((-1.0,) * dim, (1.0,) * dim)
        low, high = tuple(map(float, box[0])), tuple(map(float, box[1]))
        if len(low) != dim or len(high) != dim:
            raise ArgumentError(f"box bounds must each have {dim} entries")
        if not all(lo < hi for lo, hi in zip(low, high, strict=True)):
            raise ArgumentError(f"box must have low < high in every state, got {low} and {high}")
        self._f, self._g = f, g
        # Instance attributes shadow the class-level conventions for this one system.
        self.name = name  # type: ignore[misc]
        self.state_names = names  # type: ignore[misc]
        self.state_units = ("",) * dim  # type: ignore[misc]
        self.initial_box = (low, high)  # type: ignore[misc]
        self.smooth = smooth  # type: ignore[misc]

    def f(self, x: Tensor) -> Tensor:
        return self._checked("f", self._f(x), x)

    def g(self, x: Tensor) -> Tensor:
        return self._checked("g", self._g(x), x)

    def _checked(self, which: str, value: object, x: Tensor) -> Tensor:
        """``value`` if it is a tensor of the state's shape ``(batch, n)``; ArgumentError
        otherwise (a ``(batch,)`` result would broadcast into other dynamics)."""
        if not isinstance(value, Tensor) or tuple(value.shape) != tuple(x.shape):
            got = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
            raise ArgumentError(
                f"{self.name}: {which}(x) must return a torch tensor of shape {tuple(x.shape)} "
                f"(batch, n) for x of that shape, got {got}"
            )
        return value

    def __repr__(self) -> str:
        return f"FunctionSystem(name={self.name!r}, dim={self.n})"
