"""A nominal model's feedback linearization as the starting point of an FLNet (a prior).

The models layer cannot compute Lie derivatives (that is :mod:`flinn.analytic`, a unit of
the same layer), so the prior's maps come in as an object with the methods of
:class:`~flinn.analytic.AnalyticLinearization` that are used here (:class:`PriorMaps`);
training builds it (``flinn.training.prior``). The functions below turn its detached
float64 maps into tensors of the model's dtype that carry first-order gradients:

* ``phi_prior(x)`` with ``d phi / dx`` from the prior's Jacobian (the controller and the MPC
  differentiate ``phi`` with autograd);
* ``phi_prior^{-1}(w)`` by the prior's damped Newton iteration, certified by its residual,
  with the implicit-function gradient ``dx = J(x)^{-1} dw`` at the root, so the loss's
  gradient reaches whatever produced ``w``.
"""

from __future__ import annotations

from typing import Protocol

import torch
from torch import Tensor

__all__ = ["PriorMaps", "prior_gains", "prior_inverse", "prior_phi"]

#: Rows per call of the prior's maps: nested autograd's cost is per call below a few
#: thousand rows and its memory grows above ~10^5 (see evaluation.analytic_prediction).
_ROWS = 1 << 14


class PriorMaps(Protocol):
    """What an FLNet needs of a prior (an :class:`~flinn.analytic.AnalyticLinearization`
    of one input). Every method takes and returns detached float64 tensors."""

    n: int
    m: int
    newton_tol: float

    def phi(self, x: Tensor) -> Tensor:
        """``z = phi(x)``, (batch, n) -> (batch, n)."""

    def phi_and_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``phi(x)`` (batch, n) and ``d phi / dx`` (batch, n, n)."""

    def phi_inverse_residual(self, z: Tensor, x_guess: Tensor) -> tuple[Tensor, Tensor]:
        """Newton's iterate (batch, n) for ``phi(x) = z`` and its scaled residual (batch,)."""

    def drift_and_gain(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``v = drift + gain u``: ``L_f^n h`` and ``L_g L_f^{n-1} h``, each (batch,)."""


def _rows(x: Tensor, n: int) -> Tensor:
    return x.detach().reshape(-1, n).to(dtype=torch.float64, device="cpu")


def _in_parts(fn, *tensors: Tensor) -> tuple[Tensor, ...]:  # noqa: ANN001
    """``fn`` on row blocks of at most :data:`_ROWS`, its outputs concatenated.

    One block is ``fn`` itself, with no split: a traced export then holds no split of a
    fixed size, and runs on any batch."""
    if tensors[0].shape[0] <= _ROWS:
        out = fn(*tensors)
        return out if isinstance(out, tuple) else (out,)
    outs = [fn(*parts) for parts in zip(*(t.split(_ROWS) for t in tensors), strict=True)]
    if not isinstance(outs[0], tuple):
        return (torch.cat(outs),)
    return tuple(torch.cat(parts) for parts in zip(*outs, strict=True))


def prior_phi(maps: PriorMaps, x: Tensor) -> Tensor:
    """``phi_prior(x)`` for states ``(..., n)``, in ``x``'s dtype; differentiable in ``x``
    to first order where ``x`` requires a gradient."""
    n = maps.n
    flat = _rows(x, n)
    if not x.requires_grad:
        (value,) = _in_parts(maps.phi, flat)
        return value.reshape(x.shape).to(x)
    value, jac = _in_parts(maps.phi_and_jacobian, flat)
    dx = (x - x.detach()).reshape(-1, n, 1)
    return (value.to(x) + (jac.to(x) @ dx)[..., 0]).reshape(x.shape)


def prior_inverse(
    maps: PriorMaps, w: Tensor, guess: Tensor, fallback: Tensor | None = None
) -> Tensor:
    """``x`` with ``phi_prior(x) = w`` for ``w`` ``(..., n)``, Newton from ``guess``
    (broadcast to ``w``'s shape), in ``w``'s dtype.

    A point Newton does not settle from ``guess`` is solved again from ``fallback`` (where
    given, broadcast like ``guess``), and keeps that last iterate (the analytic baseline's
    rule, :func:`flinn.evaluation.analytic_prediction.baseline_predict`). Where ``w`` requires a
    gradient, ``x = x* + J(x*)^{-1} (w - stop_grad(w))``: the value is Newton's root ``x*``
    and the gradient the implicit function's (a singular ``J`` gives its pseudo-inverse).
    """
    n = maps.n
    flat = _rows(w, n)
    start = _rows(guess.expand_as(w), n)
    x_star, res = _in_parts(maps.phi_inverse_residual, flat, start)
    retry = ~(res <= maps.newton_tol)
    if fallback is not None and bool(retry.any()):
        rows = retry.nonzero().squeeze(1)
        again = _rows(fallback.expand_as(w), n)[rows]
        x_star[rows] = _in_parts(maps.phi_inverse_residual, flat[rows], again)[0]
    if not w.requires_grad:
        return x_star.reshape(w.shape).to(w)
    _, jac = _in_parts(maps.phi_and_jacobian, x_star)
    inv, info = torch.linalg.inv_ex(jac)
    bad = (info != 0) | ~torch.isfinite(inv).flatten(1).all(dim=1)
    if bool(bad.any()):
        inv[bad] = torch.linalg.pinv(jac[bad])
    dw = (w - w.detach()).reshape(-1, n, 1)
    return (x_star.to(w) + (inv.to(w) @ dw)[..., 0]).reshape(w.shape)


def prior_gains(maps: PriorMaps, x: Tensor) -> tuple[Tensor, Tensor]:
    """The prior's ``alpha = -drift / gain`` and ``beta = 1 / gain`` at states ``(..., n)``,
    each ``(...)`` in ``x``'s dtype (no gradient in ``x``: data states only)."""
    drift, gain = _in_parts(maps.drift_and_gain, _rows(x, maps.n))
    shape = x.shape[:-1]
    return (-drift / gain).reshape(shape).to(x), (1.0 / gain).reshape(shape).to(x)
