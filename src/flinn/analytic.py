"""Lie derivatives by automatic differentiation and the analytic feedback linearization.

For a known (possibly wrong) model ``x' = f(x) + g(x) u`` with an output ``h`` of relative
degree ``n`` (section II.A of the paper), ``z = phi(x) = (h, L_f h, ..., L_f^{n-1} h)`` and
``v = L_f^n h + L_g L_f^{n-1} h u`` turn the model into the Brunovsky chain ``z' = A z + B v``.
:func:`flinn.evaluation.analytic_prediction.baseline_predict` runs the paper's analytic baseline
(section IV.B) with it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from .brunovsky import brunovsky
from .errors import FlinnError
from .systems.base import ControlAffineSystem

__all__ = [
    "AnalyticLinearization",
    "brunovsky",
    "input_gains",
    "lie_derivatives",
    "state_batch",
]

#: An output map ``h``: states (batch, n) -> (batch,).
Output = Callable[[Tensor], Tensor]


def _first_state(x: Tensor) -> Tensor:
    return x[:, 0]


def state_batch(x: Tensor | np.ndarray | Sequence, n: int, name: str) -> Tensor:
    """``x`` as a float64 tensor of shape (batch, n), or a FlinnError naming ``name``."""
    x = torch.as_tensor(x, dtype=torch.float64)
    if x.ndim != 2 or x.shape[1] != n:
        raise FlinnError(f"{name} must have shape (batch, {n}), got {tuple(x.shape)}")
    return x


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
    if order < 0:
        raise FlinnError(f"order must be >= 0, got {order}")
    assert gradients <= order + 1
    with torch.enable_grad():
        x = x.detach().clone().requires_grad_(True)
        fx = system.f(x)
        values = [output(x)]
        if values[0].shape != x.shape[:1]:
            raise FlinnError(
                f"output h must map states (batch, n) to (batch,), got {tuple(values[0].shape)}"
            )
        grads: list[Tensor] = []
        for k in range(max(order, gradients)):
            # The graph of gradient k is only needed if L_f^{k+1} h is differentiated later.
            grad = _row_gradient(values[k], x, create_graph=k + 1 < max(order, gradients))
            if k < gradients:
                grads.append(grad)
            if k < order:
                values.append((grad * fx).sum(dim=1))
    return [v.detach() for v in values], [g.detach() for g in grads], fx.detach()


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


def input_gains(
    system: ControlAffineSystem, x: Tensor, order: int | None = None, output: Output | None = None
) -> list[Tensor]:
    """``[L_g h, L_g L_f h, ..., L_g L_f^order h]`` at ``x`` (batch, n), each (batch,).

    ``order`` defaults to ``n - 1``, the gains that decide the relative degree.
    """
    x = state_batch(x, system.n, "x")
    order = system.n - 1 if order is None else order
    if order < 0:
        raise FlinnError(f"order must be >= 0, got {order}")
    _, grads, _ = _lie_chain(system, x, order, output or _first_state, gradients=order + 1)
    gx = system.g(x)
    return [(grad * gx).sum(dim=1) for grad in grads]


class AnalyticLinearization:
    """The feedback linearization of a known model through an output of relative degree n.

    ``z = phi(x) = (h, L_f h, ..., L_f^{n-1} h)``; with ``a = L_f^n h`` and
    ``b = L_g L_f^{n-1} h``, ``v = a + b u`` and ``u = alpha(x) + beta(x) v`` with
    ``alpha = -a / b``, ``beta = 1 / b``. All methods take states ``x`` (batch, n) and return
    detached float64 tensors; ``u`` and ``v`` are (batch,).

    Args:
        model: the model the linearization is derived from (e.g. ``C1().uncertain()``).
        output: ``h: (batch, n) -> (batch,)``, default ``h(x) = x1``.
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
    """

    def __init__(
        self,
        model: ControlAffineSystem,
        output: Output | None = None,
        *,
        newton_tol: float = 1e-9,
        newton_max_iter: int = 50,
    ) -> None:
        if newton_tol <= 0:
            raise FlinnError(f"newton_tol must be > 0, got {newton_tol}")
        if newton_max_iter < 1:
            raise FlinnError(f"newton_max_iter must be >= 1, got {newton_max_iter}")
        self.model = model
        self.output = output or _first_state
        self.newton_tol = float(newton_tol)
        self.newton_max_iter = int(newton_max_iter)

    @property
    def n(self) -> int:
        """State dimension (and relative degree the output must have)."""
        return self.model.n

    def __repr__(self) -> str:
        return f"AnalyticLinearization(model={self.model!r})"

    # -- coordinates -------------------------------------------------------------------------

    def phi(self, x: Tensor) -> Tensor:
        """``z = (h, L_f h, ..., L_f^{n-1} h)`` for states (batch, n), shape (batch, n)."""
        x = state_batch(x, self.n, "x")
        values, _, _ = _lie_chain(self.model, x, self.n - 1, self.output, gradients=0)
        return torch.stack(values, dim=1)

    def phi_and_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``phi(x)`` (batch, n) and its Jacobian ``d phi_i / d x_j`` (batch, n, n)."""
        x = state_batch(x, self.n, "x")
        values, grads, _ = _lie_chain(self.model, x, self.n - 1, self.output, gradients=self.n)
        return torch.stack(values, dim=1), torch.stack(grads, dim=1)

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

    def drift_and_gain(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``a = L_f^n h`` and ``b = L_g L_f^{n-1} h`` at ``x`` (batch, n), each (batch,)."""
        x = state_batch(x, self.n, "x")
        _, grads, fx = _lie_chain(self.model, x, self.n - 1, self.output, gradients=self.n)
        a = (grads[-1] * fx).sum(dim=1)
        b = (grads[-1] * self.model.g(x)).sum(dim=1)
        return a, b

    def alpha(self, x: Tensor) -> Tensor:
        """``alpha(x) = -L_f^n h / L_g L_f^{n-1} h``, shape (batch,)."""
        a, b = self.drift_and_gain(x)
        return -a / b

    def beta(self, x: Tensor) -> Tensor:
        """``beta(x) = 1 / L_g L_f^{n-1} h``, shape (batch,)."""
        _, b = self.drift_and_gain(x)
        return 1.0 / b

    def input_to_v(self, x: Tensor, u: Tensor) -> Tensor:
        """New input ``v = L_f^n h + L_g L_f^{n-1} h u`` for ``x`` (batch, n), ``u`` (batch,)."""
        a, b = self.drift_and_gain(x)
        return a + b * torch.as_tensor(u, dtype=torch.float64).reshape(-1)

    def v_to_input(self, x: Tensor, v: Tensor) -> Tensor:
        """Original input ``u = alpha(x) + beta(x) v`` for ``x`` (batch, n), ``v`` (batch,)."""
        a, b = self.drift_and_gain(x)
        return (torch.as_tensor(v, dtype=torch.float64).reshape(-1) - a) / b

    # -- validity ----------------------------------------------------------------------------

    def check_relative_degree(self, x_samples: Tensor, tol: float = 1e-8) -> None:
        """Raise :class:`FlinnError` unless the output has relative degree n at every sample.

        At each state (batch, n), ``L_g L_f^k h`` must vanish for ``k < n - 1`` and
        ``L_g L_f^{n-1} h`` must not, both relative to ``|grad L_f^k h| |g|`` (so ``tol`` is a
        bound on the cosine between the gradient and ``g``, independent of units).
        """
        x = state_batch(x_samples, self.n, "x_samples")
        _, grads, _ = _lie_chain(self.model, x, self.n - 1, self.output, gradients=self.n)
        gx = self.model.g(x)
        g_norm = gx.norm(dim=1)
        count = x.shape[0]
        for k, grad in enumerate(grads):
            gain = (grad * gx).sum(dim=1).abs()
            bound = tol * grad.norm(dim=1) * g_norm
            if not bool(torch.isfinite(gain).all()):
                bad = int((~torch.isfinite(gain)).sum())
                raise FlinnError(f"L_g L_f^{k} h is not finite at {bad} of {count} sampled states")
            if k < self.n - 1:
                bad = gain > bound
                if bool(bad.any()):
                    raise FlinnError(
                        f"relative degree with the chosen output is not n = {self.n}: "
                        f"L_g L_f^{k} h is nonzero at {int(bad.sum())} of {count} sampled "
                        f"states (max |L_g L_f^{k} h| = {float(gain.max()):.3g}), so the "
                        f"relative degree there is {k + 1}"
                    )
            else:
                bad = ~(gain > bound)
                if bool(bad.any()):
                    raise FlinnError(
                        f"relative degree with the chosen output is not n = {self.n}: "
                        f"L_g L_f^{k} h vanishes at {int(bad.sum())} of {count} sampled states"
                    )


def _inverse(jac: Tensor) -> Tensor:
    """Row-wise inverse of Jacobians (batch, n, n); pseudo-inverse where one is singular."""
    inv, info = torch.linalg.inv_ex(jac)
    bad = (info != 0) | ~torch.isfinite(inv).flatten(1).all(dim=1)
    if bool(bad.any()):
        inv[bad] = torch.linalg.pinv(jac[bad])
    return inv
