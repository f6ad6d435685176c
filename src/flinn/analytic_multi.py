"""Vector relative degree and the decoupling matrix of a multi-input model, by autodiff.

For ``x' = f(x) + G(x) u`` with ``m`` inputs and outputs ``h_1, ..., h_p``, output ``h_i`` has
relative degree ``r_i`` when ``L_{g_j} L_f^k h_i = 0`` for every input ``j`` and ``k < r_i - 1``
while the row ``(L_{g_1} L_f^{r_i - 1} h_i, ..., L_{g_m} L_f^{r_i - 1} h_i)`` is not zero
(Isidori, *Nonlinear Control Systems*, 3rd ed., sec. 5.1). Then

    ``h_i^{(r_i)} = L_f^{r_i} h_i + sum_j L_{g_j} L_f^{r_i - 1} h_i u_j``,  i.e.  ``y^{(r)} =
    b(x) + A(x) u``

with the decoupling matrix ``A(x)`` (p, m). Where ``A`` is square and nonsingular and
``sum r_i = n``, ``u = A^{-1} (v - b)`` turns the model into the block Brunovsky form of
indices ``r`` (:func:`flinn.brunovsky.block_brunovsky`); :class:`MultiInputLinearization` is
that change of coordinates and input. The single-input counterpart is
:mod:`flinn.analytic`; like it, everything here is float64 and row by row (``f``, ``G`` and
every ``h`` must act on each row of a batch alone).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .errors import ArgumentError, FlinnError
from .systems.multi_input import MultiInputSystem

__all__ = [
    "Decoupling",
    "MultiInputLinearization",
    "RelativeDegreeError",
    "SingularDecouplingError",
    "check_decoupling",
    "decoupling",
    "decoupling_matrix",
    "default_outputs",
    "input_gain_rows",
    "output_lie_derivatives",
    "vector_relative_degree",
]

#: An output map ``h``: states (batch, n) -> (batch,).
Output = Callable[[Tensor], Tensor]


class RelativeDegreeError(FlinnError, ValueError):
    """The outputs have no well-defined (vector) relative degree on the sampled states."""


class SingularDecouplingError(RelativeDegreeError):
    """The decoupling matrix ``[L_{g_j} L_f^{r_i - 1} h_i]`` is singular at sampled states."""


@dataclass(frozen=True)
class Decoupling:
    """``y^{(r)} = drift + matrix u`` at a batch of states, float64, detached.

    Attributes:
        relative_degree: ``(r_1, ..., r_p)``.
        drift: ``b_i = L_f^{r_i} h_i``, (batch, p), output units / s^{r_i}.
        matrix: ``A_ij = L_{g_j} L_f^{r_i - 1} h_i``, (batch, p, m), per unit of input j.
    """

    relative_degree: tuple[int, ...]
    drift: Tensor
    matrix: Tensor


def _state(x: Tensor | np.ndarray | Sequence, n: int, name: str) -> Tensor:
    x = torch.as_tensor(x, dtype=torch.float64)
    if x.ndim != 2 or x.shape[1] != n or x.shape[0] < 1:
        raise ArgumentError(f"{name} must have shape (batch, {n}), got {tuple(x.shape)}")
    return x


def _state_output(index: int) -> Output:
    def h(x: Tensor) -> Tensor:
        return x[:, index]

    h.__name__ = f"x[:, {index}]"
    return h


def default_outputs(system: MultiInputSystem) -> tuple[Output, ...]:
    """``h_i(x) = x[:, system.output_states[i]]``: the first state of each chain."""
    if not system.output_states:
        raise ArgumentError(
            f"{type(system).__name__} names no output_states: give the outputs explicitly"
        )
    return tuple(_state_output(i) for i in system.output_states)


def _outputs(system: MultiInputSystem, outputs: Sequence[Output] | None) -> tuple[Output, ...]:
    if outputs is None:
        return default_outputs(system)
    outputs = tuple(outputs)
    if not outputs or not all(callable(h) for h in outputs):
        raise ArgumentError("outputs must be a non-empty sequence of callables h(x) -> (batch,)")
    return outputs


def _chain(
    system: MultiInputSystem, x: Tensor, output: Output, order: int
) -> tuple[list[Tensor], list[Tensor], Tensor]:
    """``[h, ..., L_f^order h]`` (each (batch,)), their gradients (each (batch, n)) and f(x).

    Reverse mode, nested, as :mod:`flinn.analytic`: ``L_f^{k+1} h = grad(L_f^k h) . f``; one
    backward pass per order, since row ``i`` depends on row ``i`` of ``x`` alone.
    """
    with torch.enable_grad():
        x = x.detach().clone().requires_grad_(True)
        fx = system.f(x)
        values = [output(x)]
        if values[0].shape != x.shape[:1]:
            raise ArgumentError(
                f"an output h must map states (batch, n) to (batch,), got {tuple(values[0].shape)}"
            )
        grads: list[Tensor] = []
        for k in range(order + 1):
            y = values[k]
            if y.requires_grad:
                (grad,) = torch.autograd.grad(y.sum(), x, create_graph=k < order, allow_unused=True)
            else:
                grad = None
            grads.append(torch.zeros_like(x) if grad is None else grad)
            if k < order:
                values.append((grads[k] * fx).sum(dim=1))
    return [v.detach() for v in values], [g.detach() for g in grads], fx.detach()


def output_lie_derivatives(
    system: MultiInputSystem, x: Tensor, order: int, output: Output
) -> list[Tensor]:
    """``[h, L_f h, ..., L_f^order h]`` at states ``x`` (batch, n), each (batch,)."""
    x = _state(x, system.n, "x")
    _check_order(order)
    values, _, _ = _chain(system, x, output, order)
    return values


def input_gain_rows(
    system: MultiInputSystem, x: Tensor, order: int, output: Output
) -> list[Tensor]:
    """``[L_G h, L_G L_f h, ..., L_G L_f^order h]`` at ``x`` (batch, n), each (batch, m).

    ``L_G L_f^k h`` is the row ``(L_{g_1} L_f^k h, ..., L_{g_m} L_f^k h) = grad(L_f^k h) G``.
    """
    x = _state(x, system.n, "x")
    _check_order(order)
    _, grads, _ = _chain(system, x, output, order)
    gx = system.G(x)
    return [(grad.unsqueeze(1) @ gx).squeeze(1) for grad in grads]


def _check_order(order: int) -> None:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise ArgumentError(f"order must be an integer >= 0, got {order!r}")


def _vanishes(grad: Tensor, gx: Tensor, tol: float) -> Tensor:
    """Per row, whether ``grad . g_j`` is zero for every input ``j``, relative to
    ``|grad| |g_j|`` (a cosine, independent of units), (batch,) bool."""
    gains = (grad.unsqueeze(1) @ gx).squeeze(1).abs()  # (batch, m)
    bound = tol * grad.norm(dim=1, keepdim=True) * gx.norm(dim=1)
    return (gains <= bound).all(dim=1)


def vector_relative_degree(
    system: MultiInputSystem,
    x_samples: Tensor,
    outputs: Sequence[Output] | None = None,
    tol: float = 1e-8,
) -> tuple[int, ...]:
    """The relative degree ``(r_1, ..., r_p)`` of the outputs, the same at every sample.

    ``r_i`` is the first ``k + 1`` at which the row ``L_G L_f^k h_i`` is nonzero; "zero" is
    every ``|L_{g_j} L_f^k h_i| <= tol |grad L_f^k h_i| |g_j|``. ``outputs`` default to
    :func:`default_outputs`.

    Raises:
        RelativeDegreeError: for some output the row is zero at some samples and nonzero at
            others (no relative degree on that set), or is zero up to ``k = n - 1``.
    """
    x = _state(x_samples, system.n, "x_samples")
    _check_tol(tol)
    gx = system.G(x)
    count, degrees = x.shape[0], []
    for i, h in enumerate(_outputs(system, outputs)):
        _, grads, _ = _chain(system, x, h, system.n - 1)
        for k, grad in enumerate(grads):
            finite = torch.isfinite(grad).all(dim=1) & torch.isfinite(gx).all(dim=(1, 2))
            if not bool(finite.all()):
                raise RelativeDegreeError(
                    f"output {i}: grad L_f^{k} h or G is not finite at "
                    f"{int((~finite).sum())} of {count} sampled states"
                )
            zero = _vanishes(grad, gx, tol)
            if bool(zero.all()):
                continue
            if bool(zero.any()):
                raise RelativeDegreeError(
                    f"output {i} has no relative degree on the sampled states: L_G L_f^{k} h "
                    f"vanishes at {int(zero.sum())} of {count} states and not at the others"
                )
            degrees.append(k + 1)
            break
        else:
            raise RelativeDegreeError(
                f"output {i} has no relative degree <= n = {system.n}: L_G L_f^k h vanishes "
                f"for k = 0..{system.n - 1} at all {count} sampled states"
            )
    return tuple(degrees)


def decoupling(
    system: MultiInputSystem,
    x: Tensor,
    relative_degree: Sequence[int] | None = None,
    outputs: Sequence[Output] | None = None,
) -> Decoupling:
    """``b = (L_f^{r_i} h_i)`` (batch, p) and ``A = [L_{g_j} L_f^{r_i - 1} h_i]`` (batch, p, m).

    ``relative_degree`` defaults to :func:`vector_relative_degree` on ``x`` itself (which then
    must be a set on which it is defined); given, it is trusted (no check).
    """
    x = _state(x, system.n, "x")
    hs = _outputs(system, outputs)
    if relative_degree is None:
        rel = vector_relative_degree(system, x, hs)
    else:
        rel = tuple(relative_degree)
        if len(rel) != len(hs) or not all(
            isinstance(r, (int, np.integer)) and not isinstance(r, bool) and 1 <= r <= system.n
            for r in rel
        ):
            raise ArgumentError(
                f"relative_degree must hold {len(hs)} integers in 1..{system.n}, got {rel!r}"
            )
        rel = tuple(int(r) for r in rel)
    gx = system.G(x)
    drift, rows = [], []
    for h, r in zip(hs, rel, strict=True):
        _, grads, fx = _chain(system, x, h, r - 1)
        drift.append((grads[-1] * fx).sum(dim=1))
        rows.append((grads[-1].unsqueeze(1) @ gx).squeeze(1))
    return Decoupling(rel, torch.stack(drift, dim=1), torch.stack(rows, dim=1))


def decoupling_matrix(
    system: MultiInputSystem,
    x: Tensor,
    relative_degree: Sequence[int] | None = None,
    outputs: Sequence[Output] | None = None,
) -> Tensor:
    """The decoupling matrix ``[L_{g_j} L_f^{r_i - 1} h_i]`` at ``x`` (batch, n): (batch, p, m).

    See :func:`decoupling`; :func:`check_decoupling` says whether it is invertible.
    """
    return decoupling(system, x, relative_degree, outputs).matrix


def check_decoupling(
    system: MultiInputSystem,
    x_samples: Tensor,
    relative_degree: Sequence[int] | None = None,
    outputs: Sequence[Output] | None = None,
    tol: float = 1e-8,
) -> Decoupling:
    """:func:`decoupling` at the samples, raising unless the matrix is invertible at each.

    The matrix must be square (p = m). It counts as singular where, with its rows and
    columns scaled to unit length (units of outputs and inputs drop out), its smallest
    singular value is below ``tol`` times its largest, or where it is not finite.

    Raises:
        RelativeDegreeError: as :func:`vector_relative_degree`, when it is computed here.
        SingularDecouplingError: naming how many samples failed and the worst one.
    """
    _check_tol(tol)
    result = decoupling(system, x_samples, relative_degree, outputs)
    a = result.matrix
    p, m = a.shape[1:]
    if p != m:
        raise SingularDecouplingError(
            f"the decoupling matrix is {p} x {m}: {p} outputs for {m} inputs cannot be "
            "decoupled by u = A^{-1} (v - b)"
        )
    finite = torch.isfinite(a).all(dim=2).all(dim=1)
    safe = torch.where(finite[:, None, None], a, torch.zeros_like(a))
    row = safe.norm(dim=2, keepdim=True)
    scaled = safe / torch.where(row > 0, row, torch.ones_like(row))
    col = scaled.norm(dim=1, keepdim=True)
    scaled = scaled / torch.where(col > 0, col, torch.ones_like(col))
    sv = torch.linalg.svdvals(scaled)
    ratio = sv[:, -1] / torch.where(sv[:, 0] > 0, sv[:, 0], torch.ones_like(sv[:, 0]))
    bad = ~finite | ~(ratio >= tol)
    if bool(bad.any()):
        worst = int(torch.where(bad, ratio.nan_to_num(nan=-1.0), math.inf).argmin())
        state = [round(v, 6) for v in torch.as_tensor(x_samples)[worst].tolist()]
        raise SingularDecouplingError(
            f"the decoupling matrix is singular at {int(bad.sum())} of {a.shape[0]} sampled "
            f"states (smallest scaled singular value ratio {float(ratio[worst]):.3g} < "
            f"{tol:.3g}, e.g. at x = {state})"
        )
    return result


def _check_tol(tol: float) -> None:
    if isinstance(tol, bool) or not (
        isinstance(tol, (int, float)) and math.isfinite(tol) and 0 < tol < 1
    ):
        raise ArgumentError(f"tol must be in (0, 1), got {tol!r}")


class MultiInputLinearization:
    """The feedback linearization of a known multi-input model through ``m`` outputs.

    With outputs ``h_1..h_m`` of vector relative degree ``r`` summing to ``n``, the
    coordinates are ``z = phi(x) = (h_1, L_f h_1, ..., L_f^{r_1 - 1} h_1, h_2, ...)``, one
    chain per output in the layout of :func:`flinn.brunovsky.block_brunovsky` ``(r)``, and
    ``v = b(x) + A(x) u`` (:func:`decoupling`) drives the last state of each chain; the
    inverse is ``u = A(x)^{-1} (v - b(x))``. All methods take states ``x`` (batch, n) and
    return detached float64 tensors; ``u`` and ``v`` are (batch, m). Multi-input counterpart of
    :class:`flinn.analytic.AnalyticLinearization`.

    Args:
        model: the model the linearization is derived from (e.g. ``TwoLinkArm().uncertain()``).
        outputs: ``m`` maps ``h_i: (batch, n) -> (batch,)``; default :func:`default_outputs`.
        relative_degree: ``(r_1, ..., r_m)``, summing to ``n``; default the model's
            :attr:`~flinn.systems.multi_input.MultiInputSystem.indices` (the relative degree of
            the default outputs). :meth:`check` verifies it on sampled states.
        newton_tol, newton_max_iter: how ``phi^{-1}`` is solved, as in
            :class:`~flinn.analytic.AnalyticLinearization`.

    Example:
        >>> import torch
        >>> from flinn.systems.multi_input import TwoLinkArm
        >>> lin = MultiInputLinearization(TwoLinkArm())
        >>> lin.phi(torch.tensor([[0.1, 0.2, 0.3, 0.4]], dtype=torch.float64))
        tensor([[0.1000, 0.3000, 0.2000, 0.4000]], dtype=torch.float64)
    """

    def __init__(
        self,
        model: MultiInputSystem,
        outputs: Sequence[Output] | None = None,
        relative_degree: Sequence[int] | None = None,
        *,
        newton_tol: float = 1e-9,
        newton_max_iter: int = 50,
    ) -> None:
        if not isinstance(model, MultiInputSystem):
            raise ArgumentError(f"model must be a MultiInputSystem, got {type(model).__name__}")
        if newton_tol <= 0:
            raise ArgumentError(f"newton_tol must be > 0, got {newton_tol}")
        if newton_max_iter < 1:
            raise ArgumentError(f"newton_max_iter must be >= 1, got {newton_max_iter}")
        self.model = model
        self.outputs = _outputs(model, outputs)
        if relative_degree is None:
            if outputs is not None:
                raise ArgumentError(
                    "give relative_degree with explicit outputs (see vector_relative_degree)"
                )
            relative_degree = model.indices
        self.relative_degree = _full_relative_degree(relative_degree, len(self.outputs), model)
        self.newton_tol = float(newton_tol)
        self.newton_max_iter = int(newton_max_iter)

    @property
    def n(self) -> int:
        """State dimension (the sum of the relative degrees)."""
        return self.model.n

    @property
    def m(self) -> int:
        """Input dimension (the number of outputs)."""
        return self.model.m

    def __repr__(self) -> str:
        return (
            f"MultiInputLinearization(model={self.model!r}, relative_degree={self.relative_degree})"
        )

    def _chains(self, x: Tensor) -> list[tuple[list[Tensor], list[Tensor], Tensor]]:
        """Per output, ``[h_i, ..., L_f^{r_i - 1} h_i]``, their gradients and f(x)."""
        x = _state(x, self.n, "x")
        return [
            _chain(self.model, x, h, r - 1)
            for h, r in zip(self.outputs, self.relative_degree, strict=True)
        ]

    def phi(self, x: Tensor) -> Tensor:
        """``z = phi(x)`` for states (batch, n), shape (batch, n), chain after chain."""
        return torch.stack([v for values, _, _ in self._chains(x) for v in values], dim=1)

    def phi_and_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``phi(x)`` (batch, n) and its Jacobian ``d phi_i / d x_j`` (batch, n, n)."""
        chains = self._chains(x)
        values = torch.stack([v for vs, _, _ in chains for v in vs], dim=1)
        return values, torch.stack([g for _, gs, _ in chains for g in gs], dim=1)

    def drift_and_matrix(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``b = (L_f^{r_i} h_i)`` (batch, m) and ``A = [L_{g_j} L_f^{r_i - 1} h_i]`` (batch, m, m).

        The same numbers as :func:`decoupling` (one nested-autograd pass per output).
        """
        x = _state(x, self.n, "x")
        gx = self.model.G(x)
        drift, rows = [], []
        for _, grads, fx in self._chains(x):
            drift.append((grads[-1] * fx).sum(dim=1))
            rows.append((grads[-1].unsqueeze(1) @ gx).squeeze(1))
        return torch.stack(drift, dim=1), torch.stack(rows, dim=1)

    def input_to_v(self, x: Tensor, u: Tensor) -> Tensor:
        """New inputs ``v = b(x) + A(x) u`` for ``x`` (batch, n), ``u`` (batch, m): (batch, m)."""
        b, a = self.drift_and_matrix(x)
        u = _inputs(u, b.shape[0], self.m)
        return b + (a @ u.unsqueeze(-1)).squeeze(-1)

    def v_to_input(self, x: Tensor, v: Tensor) -> Tensor:
        """Original inputs ``u = A(x)^{-1} (v - b(x))`` for ``x`` (batch, n), ``v`` (batch, m).

        Raises:
            SingularDecouplingError: ``A`` is singular at some of the states.
        """
        b, a = self.drift_and_matrix(x)
        v = _inputs(v, b.shape[0], self.m)
        u, info = torch.linalg.solve_ex(a, (v - b).unsqueeze(-1))
        if bool((info != 0).any()):
            raise SingularDecouplingError(
                f"the decoupling matrix is singular at {int((info != 0).sum())} of "
                f"{b.shape[0]} states: u = A^-1 (v - b) is undefined there"
            )
        return u.squeeze(-1)

    def check(self, x_samples: Tensor, tol: float = 1e-8) -> None:
        """Raise unless the outputs have relative degree :attr:`relative_degree` and the
        decoupling matrix is invertible at every sampled state (batch, n).

        Raises:
            RelativeDegreeError: the relative degree differs (or is not defined there).
            SingularDecouplingError: as :func:`check_decoupling`.
        """
        found = vector_relative_degree(self.model, x_samples, self.outputs, tol)
        if found != self.relative_degree:
            raise RelativeDegreeError(
                f"the outputs have relative degree {found} on the sampled states, "
                f"not {self.relative_degree}"
            )
        check_decoupling(self.model, x_samples, self.relative_degree, self.outputs, tol)


def _full_relative_degree(
    relative_degree: Sequence[int], p: int, model: MultiInputSystem
) -> tuple[int, ...]:
    """``relative_degree`` as ints, one per output, summing to ``n``, with ``p = m``."""
    rel = tuple(relative_degree)
    if len(rel) != p or not all(
        isinstance(r, (int, np.integer)) and not isinstance(r, bool) and r >= 1 for r in rel
    ):
        raise ArgumentError(f"relative_degree must hold {p} integers >= 1, got {rel!r}")
    if p != model.m:
        raise ArgumentError(f"{p} outputs for {model.m} inputs: give one output per input")
    if sum(rel) != model.n:
        raise ArgumentError(
            f"relative degree {rel} sums to {sum(rel)}, not n = {model.n}: "
            "phi would not be a change of coordinates"
        )
    return tuple(int(r) for r in rel)


def _inputs(u: Tensor, batch: int, m: int) -> Tensor:
    u = torch.as_tensor(u, dtype=torch.float64)
    if u.shape != (batch, m):
        raise ArgumentError(f"inputs must have shape ({batch}, {m}), got {tuple(u.shape)}")
    return u
