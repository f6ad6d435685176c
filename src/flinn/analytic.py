"""Lie derivatives by automatic differentiation and the analytic feedback linearization.

For a known (possibly wrong) model ``x' = f(x) + G(x) u`` with ``m`` inputs and outputs
``h_1, ..., h_p``, output ``h_i`` has relative degree ``r_i`` when ``L_{g_j} L_f^k h_i = 0``
for every input ``j`` and ``k < r_i - 1`` while the row ``(L_{g_1} L_f^{r_i - 1} h_i, ...,
L_{g_m} L_f^{r_i - 1} h_i)`` is not zero (Isidori, *Nonlinear Control Systems*, 3rd ed.,
sec. 5.1). Then

    ``h_i^{(r_i)} = L_f^{r_i} h_i + sum_j L_{g_j} L_f^{r_i - 1} h_i u_j``,  i.e.  ``y^{(r)} =
    b(x) + A(x) u``

with the decoupling matrix ``A(x)`` (p, m). Where ``A`` is square and nonsingular and
``sum r_i = n``, ``u = A^{-1} (v - b)`` turns the model into the block Brunovsky form of
indices ``r`` (:func:`flinn.brunovsky.block_brunovsky`); :class:`AnalyticLinearization` is
that change of coordinates and input. One input is one chain (section II.A of the paper):
``z = (h, L_f h, ..., L_f^{n-1} h)`` and ``v = L_f^n h + L_g L_f^{n-1} h u``, and
:func:`flinn.evaluation.analytic_prediction.baseline_predict` runs the paper's analytic
baseline (section IV.B) with it. Everything is float64 and row by row (``f``, ``G`` and every
``h`` must act on each row of a batch alone).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .brunovsky import brunovsky
from .errors import ArgumentError, FlinnError
from .systems.base import ControlAffineSystem

__all__ = [
    "AnalyticLinearization",
    "Decoupling",
    "MultiInputLinearization",
    "RelativeDegreeError",
    "SingularDecouplingError",
    "brunovsky",
    "check_decoupling",
    "decoupling",
    "decoupling_matrix",
    "default_outputs",
    "input_gain_rows",
    "input_gains",
    "lie_derivatives",
    "state_batch",
    "state_output",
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


def state_batch(x: Tensor | np.ndarray | Sequence, n: int, name: str) -> Tensor:
    """``x`` as a float64 tensor of shape (batch, n), or an ArgumentError naming ``name``."""
    x = torch.as_tensor(x, dtype=torch.float64)
    if x.ndim != 2 or x.shape[1] != n or x.shape[0] < 1:
        raise ArgumentError(f"{name} must have shape (batch, {n}), got {tuple(x.shape)}")
    return x


def state_output(index: int) -> Output:
    """The output ``h(x) = x[:, index]``; it carries ``state_index``, so that the Lie chain
    writes its gradient (a unit row) rather than differentiating it."""

    def h(x: Tensor) -> Tensor:
        return x[:, index]

    h.__name__ = f"x[:, {index}]"
    h.state_index = index  # type: ignore[attr-defined]
    return h


_first_state = state_output(0)


def default_outputs(system: ControlAffineSystem) -> tuple[Output, ...]:
    """``h_i(x) = x[:, system.output_states[i]]``: the first state of each chain."""
    if not system.output_states:
        raise ArgumentError(
            f"{type(system).__name__} names no output_states: give the outputs explicitly"
        )
    return tuple(state_output(i) for i in system.output_states)


def _outputs(
    system: ControlAffineSystem, outputs: Sequence[Output] | Output | None
) -> tuple[Output, ...]:
    if outputs is None:
        return default_outputs(system)
    outputs = (outputs,) if callable(outputs) else tuple(outputs)
    if not outputs or not all(callable(h) for h in outputs):
        raise ArgumentError("outputs must be a non-empty sequence of callables h(x) -> (batch,)")
    return outputs


def _row_gradient(y: Tensor, x: Tensor, create_graph: bool) -> Tensor:
    """Per-row gradient of a row-wise function value ``y`` (batch,) w.r.t. ``x`` (batch, n).

    Row ``i`` of ``y`` depends only on row ``i`` of ``x``, so the gradient of ``y.sum()`` is the
    stack of the per-row gradients: one backward pass instead of a vmap.
    """
    if not y.requires_grad:  # y does not depend on x at all
        return torch.zeros_like(x)
    (grad,) = torch.autograd.grad(y.sum(), x, create_graph=create_graph, allow_unused=True)
    return torch.zeros_like(x) if grad is None else grad


def _lie_chain(
    system: ControlAffineSystem, x: Tensor, order: int, output: Output, gradients: int
) -> tuple[list[Tensor], list[Tensor], Tensor]:
    """``[h, ..., L_f^order h]``, the gradients of the first ``gradients`` of them, and f(x).

    Reverse mode, nested: ``L_f^{k+1} h = grad(L_f^k h) . f``; ``gradients <= order + 1``.
    Everything returned is detached. Nested forward mode
    (``torch.func.jvp`` over ``jvp``) gives the same numbers but measured 30x slower here
    (47 ms against 1.4 ms for C3's ``L_f^4 h`` on 50 states): the per-op cost of functorch's
    wrappers grows with the nesting depth, and the baseline's ODE evaluates this thousands
    of times.
    """
    _check_order(order)
    assert gradients <= order + 1
    with torch.enable_grad():
        x = x.detach().clone().requires_grad_(True)
        fx = system.f(x)
        values = [output(x)]
        if values[0].shape != x.shape[:1]:
            raise ArgumentError(
                f"an output h must map states (batch, n) to (batch,), got {tuple(values[0].shape)}"
            )
        grads: list[Tensor] = []
        index = getattr(output, "state_index", None)
        for k in range(max(order, gradients)):
            if k == 0 and index is not None:  # h = x_index: the unit row autograd would give
                grad = torch.zeros_like(x).index_fill_(1, torch.tensor([index]), 1.0)
            else:
                # The graph of gradient k is only needed if L_f^{k+1} h is differentiated later.
                grad = _row_gradient(values[k], x, create_graph=k + 1 < max(order, gradients))
            if k < gradients:
                grads.append(grad)
            if k < order:
                values.append((grad * fx).sum(dim=1))
    return [v.detach() for v in values], [g.detach() for g in grads], fx.detach()


def _gains(grad: Tensor, gx: Tensor) -> Tensor:
    """The row ``grad . G``, ``(L_{g_1} ., ..., L_{g_m} .)``, for grad (batch, n) and G
    (batch, n, m): (batch, m)."""
    return (grad.unsqueeze(-1) * gx).sum(dim=1)


def lie_derivatives(
    system: ControlAffineSystem, x: Tensor, order: int, output: Output | None = None
) -> list[Tensor]:
    """``[h, L_f h, ..., L_f^order h]`` at states ``x`` (batch, n), each of shape (batch,).

    By automatic differentiation of ``system.f`` (any differentiable torch code; ``torch.sign``
    and ``torch.abs`` contribute their almost-everywhere derivatives). ``output`` is
    ``h: (batch, n) -> (batch,)``, default ``h(x) = x1``; ``f`` and ``h`` must act row by row.
    The results are detached float64 tensors.
    """
    x = state_batch(x, system.n, "x")
    values, _, _ = _lie_chain(system, x, order, output or _first_state, gradients=0)
    return values


def input_gain_rows(
    system: ControlAffineSystem, x: Tensor, order: int, output: Output | None = None
) -> list[Tensor]:
    """``[L_G h, L_G L_f h, ..., L_G L_f^order h]`` at ``x`` (batch, n), each (batch, m).

    ``L_G L_f^k h`` is the row ``(L_{g_1} L_f^k h, ..., L_{g_m} L_f^k h) = grad(L_f^k h) G``.
    """
    x = state_batch(x, system.n, "x")
    _check_order(order)
    _, grads, _ = _lie_chain(system, x, order, output or _first_state, gradients=order + 1)
    gx = system.G(x)
    return [_gains(grad, gx) for grad in grads]


def input_gains(
    system: ControlAffineSystem, x: Tensor, order: int | None = None, output: Output | None = None
) -> list[Tensor]:
    """:func:`input_gain_rows` with ``order`` defaulting to ``n - 1`` (the gains that decide
    the relative degree); each (batch,) for a single-input system, else (batch, m)."""
    rows = input_gain_rows(system, x, system.n - 1 if order is None else order, output)
    return [row[:, 0] for row in rows] if system.m == 1 else rows


def _check_order(order: int) -> None:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise ArgumentError(f"order must be an integer >= 0, got {order!r}")


def _vanishes(grad: Tensor, gx: Tensor, tol: float) -> Tensor:
    """Per row, whether ``grad . g_j`` is zero for every input ``j``, relative to
    ``|grad| |g_j|`` (a cosine, independent of units), (batch,) bool."""
    gains = _gains(grad, gx).abs()  # (batch, m)
    bound = tol * grad.norm(dim=1, keepdim=True) * gx.norm(dim=1)
    return (gains <= bound).all(dim=1)


def vector_relative_degree(
    system: ControlAffineSystem,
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
    x = state_batch(x_samples, system.n, "x_samples")
    _check_tol(tol)
    gx = system.G(x)
    count, degrees = x.shape[0], []
    for i, h in enumerate(_outputs(system, outputs)):
        _, grads, _ = _lie_chain(system, x, system.n - 1, h, system.n)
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
    system: ControlAffineSystem,
    x: Tensor,
    relative_degree: Sequence[int] | None = None,
    outputs: Sequence[Output] | None = None,
) -> Decoupling:
    """``b = (L_f^{r_i} h_i)`` (batch, p) and ``A = [L_{g_j} L_f^{r_i - 1} h_i]`` (batch, p, m).

    ``relative_degree`` defaults to :func:`vector_relative_degree` on ``x`` itself (which then
    must be a set on which it is defined); given, it is trusted (no check).
    """
    x = state_batch(x, system.n, "x")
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
        _, grads, fx = _lie_chain(system, x, r - 1, h, r)
        drift.append((grads[-1] * fx).sum(dim=1))
        rows.append(_gains(grads[-1], gx))
    return Decoupling(rel, torch.stack(drift, dim=1), torch.stack(rows, dim=1))


def decoupling_matrix(
    system: ControlAffineSystem,
    x: Tensor,
    relative_degree: Sequence[int] | None = None,
    outputs: Sequence[Output] | None = None,
) -> Tensor:
    """The decoupling matrix ``[L_{g_j} L_f^{r_i - 1} h_i]`` at ``x`` (batch, n): (batch, p, m).

    See :func:`decoupling`; :func:`check_decoupling` says whether it is invertible.
    """
    return decoupling(system, x, relative_degree, outputs).matrix


def check_decoupling(
    system: ControlAffineSystem,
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


class AnalyticLinearization:
    """The feedback linearization of a known model through ``m`` outputs, one chain each.

    With outputs ``h_1..h_m`` of vector relative degree ``r`` summing to ``n``, the
    coordinates are ``z = phi(x) = (h_1, L_f h_1, ..., L_f^{r_1 - 1} h_1, h_2, ...)``, one
    chain per output in the layout of :func:`flinn.brunovsky.block_brunovsky` ``(r)``, and
    ``v = b(x) + A(x) u`` (:func:`decoupling`) drives the last state of each chain; the
    inverse is ``u = alpha(x) + beta(x) v = A(x)^{-1} (v - b(x))``. All methods take states
    ``x`` (batch, n) and return detached float64 tensors; ``u`` and ``v`` are (batch, m),
    and for one input also (batch,) in and out (``alpha``, ``beta``: (batch,)).

    Args:
        model: the model the linearization is derived from (e.g. ``C1().uncertain()``).
        outputs: ``m`` maps ``h_i: (batch, n) -> (batch,)`` (one callable for one input);
            default :func:`default_outputs` (``h(x) = x1`` for one input).
        relative_degree: ``(r_1, ..., r_m)``, summing to ``n``; default the model's
            :attr:`~flinn.systems.base.ControlAffineSystem.indices` (``(n,)`` for one
            input). :meth:`check` verifies it on sampled states.
        output: the single-input spelling of ``outputs`` (one callable).
        newton_tol: :meth:`phi_inverse` accepts a point when every component of
            ``phi(x) - z`` is below ``newton_tol * (1 + |z|)``.
        newton_max_iter: Newton iterations before :meth:`phi_inverse` gives up.

    Example:
        >>> import torch
        >>> from flinn.systems import C1
        >>> lin = AnalyticLinearization(C1())
        >>> x = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
        >>> lin.phi(x)
        tensor([[1.0000, 1.7400]], dtype=torch.float64)
        >>> torch.allclose(lin.phi_inverse(lin.phi(x), torch.zeros(1, 2)), x, atol=1e-12)
        True
        >>> from flinn.systems.multi_input import TwoLinkArm
        >>> AnalyticLinearization(TwoLinkArm()).phi(torch.tensor([[0.1, 0.2, 0.3, 0.4]]))
        tensor([[0.1000, 0.3000, 0.2000, 0.4000]], dtype=torch.float64)
    """

    def __init__(
        self,
        model: ControlAffineSystem,
        outputs: Sequence[Output] | Output | None = None,
        relative_degree: Sequence[int] | None = None,
        *,
        output: Output | None = None,
        newton_tol: float = 1e-9,
        newton_max_iter: int = 50,
    ) -> None:
        if newton_tol <= 0:
            raise ArgumentError(f"newton_tol must be > 0, got {newton_tol}")
        if newton_max_iter < 1:
            raise ArgumentError(f"newton_max_iter must be >= 1, got {newton_max_iter}")
        if output is not None:
            if outputs is not None:
                raise ArgumentError("give outputs or output, not both")
            outputs = output
        self.model = model
        self.outputs = _outputs(model, outputs)
        if relative_degree is None:
            if outputs is not None and model.m > 1:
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

    @property
    def output(self) -> Output:
        """The output of a single-input linearization, ``h``."""
        return self.outputs[0]

    def __repr__(self) -> str:
        if self.m == 1:
            return f"AnalyticLinearization(model={self.model!r})"
        return (
            f"AnalyticLinearization(model={self.model!r}, relative_degree={self.relative_degree})"
        )

    # -- coordinates -------------------------------------------------------------------------

    def _chains(
        self, x: Tensor, gradients: bool
    ) -> list[tuple[list[Tensor], list[Tensor], Tensor]]:
        """Per output, ``[h_i, ..., L_f^{r_i - 1} h_i]``, their gradients (where asked) and f."""
        x = state_batch(x, self.n, "x")
        return [
            _lie_chain(self.model, x, r - 1, h, r if gradients else 0)
            for h, r in zip(self.outputs, self.relative_degree, strict=True)
        ]

    def phi(self, x: Tensor) -> Tensor:
        """``z = phi(x)`` for states (batch, n), shape (batch, n), chain after chain."""
        return torch.stack([v for values, _, _ in self._chains(x, False) for v in values], dim=1)

    def phi_and_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``phi(x)`` (batch, n) and its Jacobian ``d phi_i / d x_j`` (batch, n, n)."""
        chains = self._chains(x, True)
        values = torch.stack([v for vs, _, _ in chains for v in vs], dim=1)
        return values, torch.stack([g for _, gs, _ in chains for g in gs], dim=1)

    def phi_inverse(self, z: Tensor, x_guess: Tensor, strict: bool = True) -> Tensor:
        """States ``x`` (batch, n) with ``phi(x) = z``, by damped Newton from ``x_guess``.

        ``strict=False`` returns the last iterate where Newton did not converge instead of
        raising (see :meth:`phi_inverse_residual` to know where).

        Batched: every row has its own Newton iteration, damped by halving the step until
        either the natural monotonicity test holds (Deuflhard: the simplified Newton
        correction ``J(x)^{-1} (phi(x + t dx) - z)`` shrinks) or the scaled residual
        decreases. Each test alone stalled on C3: the residual test crawls along a badly
        scaled valley (``L_f^3 h`` in the thousands where ``x1`` is a few radians), the
        affine-invariant one creeps up to a kink of ``phi`` (C3's ``|x1 - x3|``) with the
        Jacobian of the wrong side. Raises :class:`FlinnError` naming how many points failed and
        the largest scaled residual ``|phi(x) - z| / (1 + |z|)`` when some point does not
        get below ``newton_tol`` within ``newton_max_iter`` iterations.
        """
        x, res = self.phi_inverse_residual(z, x_guess)
        failed = ~(res <= self.newton_tol)
        if strict and bool(failed.any()):
            count = int(failed.sum())
            worst = float(res[failed].nan_to_num(nan=math.inf).max())
            raise FlinnError(
                f"phi_inverse did not converge at {count} of {z.shape[0]} points: max scaled "
                f"residual |phi(x) - z| / (1 + |z|) = {worst:.3g} > newton_tol = "
                f"{self.newton_tol:.3g} within {self.newton_max_iter} Newton iterations"
            )
        return x

    def phi_inverse_residual(self, z: Tensor, x_guess: Tensor) -> tuple[Tensor, Tensor]:
        """Newton's iterate (batch, n) and its scaled residual (batch,), without a verdict."""
        z = state_batch(z, self.n, "z")
        x = state_batch(x_guess, self.n, "x_guess").clone()
        if x.shape != z.shape:
            raise FlinnError(f"x_guess has shape {tuple(x.shape)} but z has {tuple(z.shape)}")
        scale = 1.0 + z.abs()
        eps = torch.finfo(torch.float64).eps
        stop = 16 * eps  # a row stops at round-off level; newton_tol decides acceptance
        res = ((self.phi(x) - z) / scale).abs().amax(dim=1)
        active = ~(res <= stop)  # includes non-finite residuals
        for _ in range(self.newton_max_iter):
            rows = active.nonzero().squeeze(1)
            if rows.numel() == 0:
                break
            xa, za, sa = x[rows], z[rows], scale[rows]
            value, jac = self.phi_and_jacobian(xa)
            inv = _inverse(jac)
            step = -(inv @ (value - za).unsqueeze(-1)).squeeze(-1)
            size = step.norm(dim=1)
            merit = ((value - za) / sa).norm(dim=1)
            tiny = step.abs().amax(dim=1) <= 1e-13 * (1.0 + xa.abs().amax(dim=1))
            x_new, res_new = xa.clone(), res[rows].clone()
            x_new[tiny] += step[tiny]  # already converged to round-off: take the step, stop
            accepted = torch.zeros(rows.numel(), dtype=torch.bool)
            t = torch.ones(rows.numel(), dtype=torch.float64)
            pending = torch.isfinite(step).all(dim=1) & ~tiny
            for _ in range(30):
                idx = pending.nonzero().squeeze(1)
                if idx.numel() == 0:
                    break
                cand = xa[idx] + t[idx, None] * step[idx]
                rc = self.phi(cand) - za[idx]
                simplified = (inv[idx] @ rc.unsqueeze(-1)).squeeze(-1).norm(dim=1)
                natural = simplified <= (1.0 - t[idx] / 4) * size[idx]
                decrease = (rc / sa[idx]).norm(dim=1) <= (1.0 - 1e-4 * t[idx]) * merit[idx]
                ok = torch.isfinite(rc).all(dim=1) & (natural | decrease)
                good = idx[ok]
                x_new[good] = cand[ok]
                res_new[good] = (rc[ok] / sa[idx[ok]]).abs().amax(dim=1)
                accepted[good] = True
                pending[good] = False
                t[idx[~ok]] *= 0.5
            x[rows], res[rows] = x_new, res_new
            # Rows whose damping found no acceptable step stop too; the check below decides.
            active[rows] = accepted & ~(res_new <= stop)
        return x, res

    # -- input transformation ----------------------------------------------------------------

    def drift_and_matrix(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``b = (L_f^{r_i} h_i)`` (batch, m) and ``A = [L_{g_j} L_f^{r_i - 1} h_i]`` (batch, m, m).

        The same numbers as :func:`decoupling` (one nested-autograd pass per output).
        """
        _, drift, matrix = self.phi_drift_and_matrix(x)
        return drift, matrix

    def phi_drift_and_matrix(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`phi` and :meth:`drift_and_matrix` from one pass of Lie derivatives:
        ``(z (batch, n), b (batch, m), A (batch, m, m))``."""
        x = state_batch(x, self.n, "x")
        gx = self.model.G(x)
        drift, rows = [], []
        chains = self._chains(x, True)
        for _, grads, fx in chains:
            drift.append((grads[-1] * fx).sum(dim=1))
            rows.append(_gains(grads[-1], gx))
        z = torch.stack([v for values, _, _ in chains for v in values], dim=1)
        return z, torch.stack(drift, dim=1), torch.stack(rows, dim=1)

    def drift_and_gain(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """One input: ``a = L_f^n h`` and ``b = L_g L_f^{n-1} h`` at ``x`` (batch, n), each
        (batch,)."""
        self._require_one_input("drift_and_gain")
        drift, matrix = self.drift_and_matrix(x)
        return drift[:, 0], matrix[:, 0, 0]

    def alpha(self, x: Tensor) -> Tensor:
        """``alpha(x) = -A(x)^{-1} b(x)``, (batch, m); (batch,) for one input (``-a / b``)."""
        drift, matrix = self.drift_and_matrix(x)
        return self._restore(-self._solve(matrix, drift), one_input=self.m == 1)

    def beta(self, x: Tensor) -> Tensor:
        """``beta(x) = A(x)^{-1}``, (batch, m, m); (batch,) for one input (``1 / b``)."""
        _, matrix = self.drift_and_matrix(x)
        beta = self._solve(matrix, torch.eye(self.m, dtype=torch.float64).expand_as(matrix))
        return beta[:, 0, 0] if self.m == 1 else beta

    def input_to_v(self, x: Tensor, u: Tensor) -> Tensor:
        """New inputs ``v = b(x) + A(x) u`` for ``x`` (batch, n), ``u`` (batch, m) (or
        (batch,) for one input): the shape of ``u``."""
        drift, matrix = self.drift_and_matrix(x)
        u, flat = self._inputs(u, drift.shape[0])
        return self._restore(drift + (matrix @ u.unsqueeze(-1)).squeeze(-1), flat)

    def v_to_input(self, x: Tensor, v: Tensor) -> Tensor:
        """Original inputs ``u = A(x)^{-1} (v - b(x))`` for ``x`` (batch, n), ``v`` (batch, m)
        (or (batch,) for one input): the shape of ``v``.

        Raises:
            SingularDecouplingError: ``A`` is singular at some of the states.
        """
        drift, matrix = self.drift_and_matrix(x)
        v, flat = self._inputs(v, drift.shape[0])
        return self._restore(self._solve(matrix, v - drift), flat)

    @staticmethod
    def _solve(matrix: Tensor, rhs: Tensor) -> Tensor:
        """``A^{-1} rhs`` row by row, for rhs (batch, m) or (batch, m, k)."""
        if matrix.shape[-1] == 1:  # one input: the division itself (solve rounds otherwise)
            return rhs / (matrix[:, 0] if rhs.ndim == 2 else matrix)
        column = rhs.ndim == 2
        u, info = torch.linalg.solve_ex(matrix, rhs.unsqueeze(-1) if column else rhs)
        if bool((info != 0).any()):
            raise SingularDecouplingError(
                f"the decoupling matrix is singular at {int((info != 0).sum())} of "
                f"{matrix.shape[0]} states: u = A^-1 (v - b) is undefined there"
            )
        return u.squeeze(-1) if column else u

    def _inputs(self, u: Tensor, batch: int) -> tuple[Tensor, bool]:
        """``u`` as (batch, m) float64, and whether it came as the single-input (batch,)."""
        u = torch.as_tensor(u, dtype=torch.float64)
        flat = self.m == 1 and u.ndim == 1
        if flat:
            u = u.reshape(-1, 1)
        if u.shape != (batch, self.m):
            raise ArgumentError(f"inputs must have shape ({batch}, {self.m}), got {tuple(u.shape)}")
        return u, flat

    @staticmethod
    def _restore(u: Tensor, one_input: bool) -> Tensor:
        return u[:, 0] if one_input else u

    def _require_one_input(self, what: str) -> None:
        if self.m != 1:
            raise ArgumentError(
                f"{what} is for one input; this model has {self.m}: use drift_and_matrix"
            )

    # -- validity ----------------------------------------------------------------------------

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

    #: The former single-input name of :meth:`check`.
    check_relative_degree = check


#: The former multi-input name: one class for every m.
MultiInputLinearization = AnalyticLinearization


def _full_relative_degree(
    relative_degree: Sequence[int], p: int, model: ControlAffineSystem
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


def _inverse(jac: Tensor) -> Tensor:
    """Row-wise inverse of Jacobians (batch, n, n); pseudo-inverse where one is singular,
    NaN where one is not finite (a state that blew up: the Newton step then says so)."""
    inv, info = torch.linalg.inv_ex(jac)
    bad = (info != 0) | ~torch.isfinite(inv).flatten(1).all(dim=1)
    finite = torch.isfinite(jac).flatten(1).all(dim=1)
    singular = bad & finite
    if bool(singular.any()):
        inv[singular] = torch.linalg.pinv(jac[singular])
    inv[~finite] = torch.nan
    return inv
