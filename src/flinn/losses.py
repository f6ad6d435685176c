"""The paper's training losses L1-L4 (section III.B), flinn's one-step term L5, and their
weighted sum."""

from __future__ import annotations

import functools
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from .errors import ArgumentError, ConfigError
from .models.flnet import FLNet, Rollout
from .models.linear import DiscreteLinearModel

__all__ = [
    "EPS2",
    "LossTerms",
    "LossWeights",
    "controllability_loss",
    "eps3_from_inputs",
    "flinn_loss",
    "increment_scale",
    "input_bound_loss",
    "one_step_loss",
    "pole_magnitude_loss",
    "shot_windows",
    "trajectory_loss",
]

#: Default floor of L2, as a fraction of the initial chain's controllability
#: ``|det Gamma| / |det Gamma_0|``; for the chain with ``B_c`` scaled by mu the ratio is about
#: ``mu^n``, so 1e-3 still allows B to shrink ~30x at n = 2 and ~5.6x at n = 4 untouched.
EPS2 = 1e-3
_FLOAT_MAX = torch.finfo(torch.float64).max  # a larger int has no float


@dataclass(frozen=True)
class LossWeights:
    """Weights of ``L = a1 L1 + a2 L2 + a3 L3 + a4 L4 + a5 L5``.

    ``a2, a3 << a1`` as in the paper: L2 and L3 are barriers that are flat (constant,
    zero gradient) in their good regimes and only steer when controllability collapses or
    ``|v|`` exceeds ``eps3``. ``a4 = 0``: the paper adds L4 only to pull poles to the unit
    circle, optionally. ``a5`` weighs flinn's one-step term (:func:`one_step_loss`), which
    the paper does not have. It makes the learned input gain right, so that a loop designed
    on ``(A, B)`` holds on the plant, at a cost in open-loop accuracy over long horizons
    (docs/closed_loop_notes.md); the default ``a5 = 0`` is the paper's loss exactly.
    """

    a1: float = 1.0
    a2: float = 1e-3
    a3: float = 1e-2
    a4: float = 0.0
    a5: float = 0.0
    #: Weight of a prior model's correction penalty (:meth:`FLNet.prior_penalty`): keeps
    #: the learned maps near the prior's where the data say little. Unused without a prior.
    prior_weight: float = 1e-2
    #: L1 with every step of the window on an equal footing (:func:`trajectory_loss`);
    #: False (default): the paper's mean, where the late steps' errors dominate.
    balance_horizons: bool = False
    #: Multiple shooting: with ``shooting = S > 0``, L1 is the mean of the window's one
    #: shot from its first state and of its shots of S steps, each from the measured state
    #: at its start (:func:`shot_windows`). 0 (default): the paper's single shot.
    shooting: int = 0

    def __post_init__(self) -> None:
        for name in ("a1", "a2", "a3", "a4", "a5", "prior_weight"):
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not (ok and 0 <= value <= _FLOAT_MAX):
                raise ConfigError(f"LossWeights.{name} must be a finite number >= 0, got {value!r}")
        if not isinstance(self.balance_horizons, bool):
            raise ConfigError(
                f"LossWeights.balance_horizons must be true or false, got {self.balance_horizons!r}"
            )
        shooting = self.shooting
        if isinstance(shooting, bool) or not isinstance(shooting, int) or shooting < 0:
            raise ConfigError(f"LossWeights.shooting must be an integer >= 0, got {shooting!r}")


@dataclass(frozen=True)
class LossTerms:
    """The loss of one batch of windows; every field a scalar tensor.

    ``total`` carries the graph; the terms do too (for inspection). ``l5`` is 0 (and not
    computed) when ``a5 = 0``. ``controllability`` is
    ``|det Gamma| / |det Gamma_0|`` and ``max_abs_v`` the largest ``|v|``, both detached.
    In their good regimes L2 and L3 are the constants ``1/eps2`` and ``eps3``.
    """

    total: Tensor
    l1: Tensor
    l2: Tensor
    l3: Tensor
    l4: Tensor
    l5: Tensor
    controllability: Tensor
    max_abs_v: Tensor

    def as_floats(self) -> dict[str, float]:
        """Every field as a Python float (for logging)."""
        return {k: float(getattr(self, k).detach()) for k in self.__dataclass_fields__}


def trajectory_loss(
    x_hat: Tensor,
    x: Tensor,
    state_weights: Sequence[float] | Tensor | None = None,
    balance_horizons: bool = False,
) -> Tensor:
    """L1: ``mean over batch and steps of sum_i w_i (x_hat_i - x_i)^2``.

    With ``balance_horizons``, step ``k``'s mean error ``E_k`` counts relative to its own
    size: ``L1 = mean_k (E_k / sg(E_k)) * sg(mean_k E_k)`` (``sg``: no gradient). The value
    is the paper's L1; the gradient gives every step the same weight, so the first steps,
    whose errors are orders of magnitude below the last ones', are not drowned out.

    Args:
        x_hat: predicted states, ``(batch, m, n)``.
        x: measured states at the same steps, ``(batch, m, n)``.
        state_weights: per-state weights ``(n,)`` (C3 uses 4 on the angles); default 1.
        balance_horizons: as above; default False (the paper's L1).
    """
    err = (x_hat - x.to(x_hat)) ** 2
    if state_weights is not None:
        w = torch.as_tensor(state_weights).to(err)
        if w.shape != err.shape[-1:]:
            raise ArgumentError(
                f"state_weights must have {err.shape[-1]} entries, got {tuple(w.shape)}"
            )
        err = err * w
    if not balance_horizons:
        return err.sum(dim=-1).mean()
    per_step = err.sum(dim=-1).mean(dim=0)  # (m,)
    size = per_step.detach()
    return (per_step / size.clamp_min(torch.finfo(size.dtype).tiny)).mean() * size.mean()


def shot_windows(x: Tensor, u: Tensor, length: int) -> tuple[Tensor, Tensor]:
    """Windows cut into shots of ``length`` steps, each starting at a measured state.

    Shot ``j`` of a window covers its steps ``j length .. (j + 1) length``; steps after the
    last whole shot are left out.

    Args:
        x: states, ``(batch, m + 1, n)``.
        u: inputs, ``(batch, m + 1)``, or ``(batch, m + 1, inputs)``.
        length: steps per shot, ``1 <= length <= m``.

    Returns:
        ``(batch * (m // length), length + 1, n)`` states and the inputs cut alike.
    """
    xs = x.unfold(1, length + 1, length).movedim(-1, 2)  # (batch, shots, length + 1, n)
    us = u.unfold(1, length + 1, length).movedim(-1, 2)
    return xs.reshape(-1, length + 1, x.shape[-1]), us.reshape(-1, length + 1, *u.shape[2:])


def controllability_loss(linear: DiscreteLinearModel, eps2: float = EPS2) -> Tensor:
    """L2: ``1 / min(c, eps2)`` with ``c = |det Gamma| / |det Gamma_0|`` (scale-aware).

    The printed ``1 / min(|det Gamma|, eps2)`` is unusable for sampled chains
    (``det Gamma_0 = dt^(n(n+1)/2)``, ~1e-23 for C3): any fixed ``eps2`` would be in units
    of ``dt^10``. Using the ratio, ``eps2`` is a fraction of the initial controllability and
    is meaningful in float32. Remark 1 holds exactly: for ``c >= eps2`` the loss is the
    constant ``1/eps2`` and its gradient is zero (``torch.where`` routes no gradient to c).
    """
    if not (isinstance(eps2, (int, float)) and 0 < eps2 <= _FLOAT_MAX):
        raise ArgumentError(f"eps2 must be > 0, got {eps2!r}")
    return _inverse_floor(linear.controllability_ratio(), eps2)


def _inverse_floor(c: Tensor, eps2: float) -> Tensor:
    """``1 / min(c, eps2)`` with no gradient reaching ``c`` where ``c >= eps2``."""
    return 1.0 / torch.where(c < eps2, c, torch.full_like(c, eps2))


def _detached_ratio(linear: DiscreteLinearModel) -> Tensor:
    with torch.no_grad():
        return linear.controllability_ratio()


def input_bound_loss(v: Tensor, eps3: float) -> Tensor:
    """L3: ``mean of max(|v|, eps3)`` over all new inputs ``v`` (any shape).

    Remark 2 holds exactly: where ``|v| <= eps3`` the term is the constant ``eps3`` with zero
    gradient (also at ``|v| == eps3``).
    """
    mag = v.abs()
    return torch.where(mag > eps3, mag, torch.full_like(mag, eps3)).mean()


def pole_magnitude_loss(linear: DiscreteLinearModel) -> Tensor:
    """L4: ``| |det A| - 1 |``; ``det A = exp(dt tr A_c)`` is exact, so it is float32-safe."""
    return (linear.det_A().abs() - 1.0).abs()


#: Steps per window at which L5 is evaluated (evenly strided): neighbouring steps of one
#: window carry nearly the same information, and each point costs a pass of phi and phi^-1.
STEP_POINTS_PER_WINDOW = 16


def increment_scale(x: Tensor, dt: float) -> Tensor:
    """Mean squared rate of the data's increments per state, ``(n,)``: the ``s^2`` of
    :func:`one_step_loss`, from trajectories ``x`` of shape ``(..., K, n)`` (float64)."""
    rate = torch.diff(x.detach().double(), dim=-2) / dt
    return (rate**2).reshape(-1, x.shape[-1]).mean(dim=0)


def one_step_loss(
    model: FLNet,
    x: Tensor,
    v: Tensor,
    scale: Tensor,
    state_weights: Sequence[float] | Tensor | None = None,
) -> Tensor:
    """L5: the one-step error from *measured* states, in units of the data's increments.

    ``x_hat1[k] = phi^-1(A phi(x[k]) + B v[k])`` and, per state ``i``,
    ``L5 = mean_k sum_i w_i ((x_hat1[k]_i - x[k+1]_i) / dt)^2 / (s_i^2 + r_ki^2)``, where
    ``r_k = (x[k+1] - x[k]) / dt`` is the sample's own rate and ``s_i^2`` the data's mean
    squared rate (:func:`increment_scale`). The ``r^2`` term keeps large increments (C1's
    cubic at ``|x1| ~ 10``) from swamping those near the equilibria, where a controller
    works. Evaluated at :data:`STEP_POINTS_PER_WINDOW` evenly strided steps of each window.

    Args:
        model: the model.
        x: measured states, ``(batch, m + 1, n)``.
        v: new inputs from the measured states, ``(batch, m)`` (``Rollout.v``); for a model
            with several inputs ``(batch, m, inputs)``.
        scale: ``s^2``, ``(n,)``.
        state_weights: per-state weights ``(n,)`` (the unnormalised L1 weights); default 1.
    """
    m = v.shape[1]
    stride = max(1, -(-m // STEP_POINTS_PER_WINDOW))
    ks = torch.arange(0, m, stride, device=x.device)
    x = x.to(v)
    x_k, x_next = x[:, ks], x[:, ks + 1]
    # With a prior, Newton starts from the step's own state, a sample away from the root.
    x_hat = model.phi_inverse(model.linear.step(model.phi(x_k), v[:, ks]), guess=x_k)
    rate = (x_next - x_k) / model.dt
    err = ((x_hat - x_next) / model.dt) ** 2 / (scale.to(x_hat) + rate**2)
    if state_weights is not None:
        err = err * torch.as_tensor(state_weights).to(x_hat)
    return err.sum(dim=-1).mean()


def eps3_from_inputs(model: FLNet, u: Tensor, margin: float = 1.1) -> float:
    """``eps3 = margin * max |u~|`` over training inputs ``u`` (any shape; ``(..., m)`` for a
    model with m inputs, the max over every input).

    L3 bounds the raw ``v = (u - alpha) / beta``; because ``beta = std_u * p(b)`` carries the
    input's scale, ``v = (u~ - a) / p(b)`` is in *normalised* input units, so the paper's
    "just above the training input's max |u|" is taken on ``u~ = (u - mean_u) / std_u``.
    Call after :meth:`FLNet.from_data_statistics`. With the default (identity) input
    normaliser this is the paper's rule on physical ``u``.
    """
    if not margin > 0:
        raise ArgumentError(f"margin must be > 0, got {margin}")
    with torch.no_grad():
        # One input: u of any shape; m inputs: (..., m), each normalised by its own scale.
        u_tilde = model.u_norm(u.to(model.u_norm.mean).reshape(-1, model.u_norm.size))
        return float(margin * u_tilde.abs().max())


def flinn_loss(
    model: FLNet,
    x: Tensor,
    u: Tensor,
    *,
    eps3: float,
    weights: LossWeights | None = None,
    state_weights: Sequence[float] | Tensor | None = None,
    eps2: float = EPS2,
    rollout: Rollout | None = None,
    step_scale: Tensor | None = None,
    step_weights: Sequence[float] | Tensor | None = None,
) -> LossTerms:
    """The loss ``a1 L1 + a2 L2 + a3 L3 + a4 L4 + a5 L5`` on windows ``x``, ``u``.

    Args:
        model: the model.
        x: measured states, ``(batch, m + 1, n)``.
        u: inputs, ``(batch, m + 1)``; for a model with several inputs
            ``(batch, m + 1, inputs)`` (L3 then bounds every entry of ``v``, and L2 is the
            Kronecker-column ratio of :meth:`DiscreteLinearModel.controllability_ratio`).
        eps3: bound on ``|v|`` (see :func:`eps3_from_inputs`).
        weights: ``a1..a4``; default :class:`LossWeights`.
        state_weights: per-state weights of L1, ``(n,)``.
        eps2: floor of L2 as a fraction of the initial controllability.
        rollout: a precomputed ``model.rollout(x, u)`` to reuse.
        step_scale: L5's ``s^2`` ``(n,)`` (:func:`increment_scale` of the training data);
            default: that of the batch ``x``.
        step_weights: L5's per-state weights ``(n,)``; default 1.
    """
    if not eps3 > 0:
        raise ArgumentError(f"eps3 must be > 0, got {eps3}")
    w = weights if weights is not None else LossWeights()
    r = rollout if rollout is not None else model.rollout(x, u)
    l1 = trajectory_loss(r.x_hat, x[:, 1:], state_weights, w.balance_horizons)
    if 0 < w.shooting < x.shape[1] - 1:
        x_shots, u_shots = shot_windows(x, u, w.shooting)
        x_hat = model.rollout(x_shots, u_shots).x_hat
        l1 = (l1 + trajectory_loss(x_hat, x_shots[:, 1:], state_weights, w.balance_horizons)) / 2
    terms = {
        "l1": l1,
        "l2": controllability_loss(model.linear, eps2),
        "l3": input_bound_loss(r.v, eps3),
        "l4": pole_magnitude_loss(model.linear),
    }
    # a1 L1 + a2 L2 + a3 L3 + a4 L4, added in that order: term "li" has the weight "ai".
    total = functools.reduce(operator.add, (getattr(w, "a" + k[1:]) * t for k, t in terms.items()))
    if model.has_prior and w.prior_weight > 0:
        # The corrections at every tenth state of the windows (the penalty is a mean).
        total = total + w.prior_weight * model.prior_penalty(x[:, :-1:10])
    terms["l5"] = torch.zeros_like(terms["l1"])
    if w.a5 > 0:
        scale = step_scale if step_scale is not None else increment_scale(x, model.dt)
        terms["l5"] = one_step_loss(model, x, r.v, scale, step_weights)
        total = total + w.a5 * terms["l5"]
    # controllability is reported, not trained: a second small matrix_exp is cheaper than
    # two code paths.
    ratio, max_v = _detached_ratio(model.linear), r.v.detach().abs().max()
    return LossTerms(total, **terms, controllability=ratio, max_abs_v=max_v)
