"""The servo law of :mod:`flinn.feedback.servo` for ``m >= 2`` inputs.

For a linearisation ``z = phi(x)``, ``u = alpha(x) + beta(x) v`` with ``alpha (m,)`` and an
invertible ``beta (m, m)``, and the discrete model ``z[k+1] = A z[k] + B v[k]`` with
``B (n, m)`` at period ``dt``, the law at sample ``k`` is

    ``v[k] = v_ff[k] + K (z[k] - z_ref[k]) + K_i q[k]``,            ``K (m, n)``, ``K_i (m, m)``
    ``u[k] = sat(alpha(x[k]) + beta(x[k]) v[k])``,                   saturated per input,
    ``q[k+1] = q[k] + dt (y[k] - y_ref[k])``,                        one integrator per output,

with the outputs ``y = x[outputs]``, one state per input (the first state of each chain:
the outputs whose steady values fix the equilibrium, e.g. the joint angles of an arm). The
feed-forward is the least-squares ``v_ff = B^+ (z_ref[k+1] - A z_ref[k])``. Why each part is
there is said in :mod:`flinn.feedback.servo`; the single-input classes are unchanged.

Anti-windup per integrator: integrator ``i`` is frozen at a sample where its increment would
push some clipped input further beyond its limit (for one input this is the single-input
rule). The trust-region flags are per input (:class:`~flinn.feedback.DomainFlags`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import ControlError
from .design import _as_numpy, _input_weight, augment_integral, lqr_gain, place_gain
from .servo import _vector
from .trust_region import DomainFlags, TrustRegion, input_bounds_multi

__all__ = ["MultiServoController", "chain_outputs"]


def chain_outputs(indices: Sequence[int]) -> tuple[int, ...]:
    """The first state of each chain of controllability indices ``(k_1, ..., k_m)``:
    ``(0, k_1, k_1 + k_2, ...)``. Example: ``chain_outputs((2, 1)) == (0, 2)``."""
    starts, total = [], 0
    for k in indices:
        starts.append(total)
        total += int(k)
    return tuple(starts)


class MultiServoController:
    """Base of the ``m``-input controllers through a linearisation; subclasses supply ``phi``,
    ``alpha`` ``(batch, m)``, ``beta`` ``(batch, m, m)`` and the Jacobian of ``phi``.

    Call contract, as for one input:

    * ``ctrl.reset(batch)`` clears the ``m`` integrators of ``batch`` parallel loops;
    * ``u = ctrl(x)`` for float64 states ``(batch, n)`` returns ``(batch, m)``, to hold for
      :attr:`dt` seconds; ``ctrl(x, x_ref, x_ref_next)`` tracks a moving target;
    * :attr:`last_flags` has per-loop trust-region flags, the input ones ``(batch, m)``.

    Design (at most one of ``K``, ``poles``, ``lqr``; none gives ``K = 0``):

    * ``poles``: ``n`` discrete poles for ``eig(A + B K)`` (the integrators then all get
      :attr:`integral_pole`), or ``n + m`` for the whole augmented loop. A pole may repeat
      at most ``m`` times (``control.place``); the same poles for each chain are allowed;
    * ``K``: ``(m, n)`` (integrators placed at ``integral_pole`` when ``integral=True``) or
      ``(m, n + m)`` ``[K, K_i]``;
    * ``lqr=(Q, R)``: weights on ``x - x_eq`` (``Q (n, n)``, or ``(n + m, n + m)`` with the
      integrators last) and on ``u - u_eq`` (``R``: a number, ``m`` entries or ``(m, m)``),
      translated to ``z`` and ``v`` through the Jacobian of ``phi`` and ``beta(x_eq)``.

    Saturation (``u_limit``): see :func:`~flinn.feedback.trust_region.input_bounds_multi`.
    """

    def __init__(
        self,
        pair: tuple[np.ndarray, np.ndarray],
        dt: float,
        region: TrustRegion,
        K: Any = None,  # noqa: N803
        *,
        poles: Sequence[complex] | np.ndarray | None = None,
        lqr: tuple[Any, Any] | None = None,
        x_eq: Any = None,
        u_limit: Any = None,
        integral: bool | None = None,
        integral_pole: complex | None = None,
        integral_weight: float = 1.0,
        outputs: Sequence[int] | None = None,
        feedforward: bool = True,
    ) -> None:
        a, b = pair
        n, m = b.shape
        self.n, self.m, self.dt = n, m, float(dt)
        self._a, self._b = a, b
        self.region = region
        if sum(spec is not None for spec in (K, poles, lqr)) > 1:
            raise ControlError("give at most one of K, poles and lqr")
        self.outputs = self._check_outputs(outputs)
        self.x_eq = np.zeros(n) if x_eq is None else _vector(x_eq, n, "x_eq")
        self.u_bounds = input_bounds_multi(u_limit, region, m)
        self.u_limit = u_limit
        self.feedforward = bool(feedforward)

        x_eq_t = torch.as_tensor(self.x_eq)[None]
        self.z_eq = self._phi(x_eq_t)[0].numpy()
        jac = self._jacobian(self.x_eq)
        if not np.isfinite(jac).all() or np.linalg.cond(jac) > 1e12:
            raise ControlError("phi is not invertible at x_eq (singular Jacobian)")
        self._jac = jac
        #: Output rows in z, ``(m, n)``: y - y_eq ~ C (z - z_eq) near x_eq.
        self.c = np.linalg.solve(jac.T, np.eye(n)[list(self.outputs)].T).T
        _, beta_eq = self._alpha_beta(x_eq_t)
        self._beta_eq = beta_eq[0].numpy()

        k_full, self.integral = self._design(
            K, poles, lqr, integral, integral_pole, integral_weight
        )
        self.K = k_full[:, :n]
        self.K_i = k_full[:, n:] if self.integral else np.zeros((m, m))
        if self.integral:
            a_aug, b_aug = augment_integral((a, b), self.c, self.dt)
            self.poles = np.linalg.eigvals(a_aug + b_aug @ k_full)
        else:
            self.poles = np.linalg.eigvals(a + b @ self.K)
        self._b_pinv = np.linalg.pinv(b)  # (m, n)
        self.v_eq = self._feedforward(self.z_eq, self.z_eq)
        self._q: Tensor | None = None
        self.last_flags: DomainFlags | None = None

    # -- what a subclass supplies -----------------------------------------------------------

    def _phi(self, x: Tensor) -> Tensor:
        """``z = phi(x)``, float64 ``(batch, n)``."""
        raise NotImplementedError

    def _alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(alpha (batch, m), beta (batch, m, m))``, float64."""
        raise NotImplementedError

    def _jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d phi / d x`` at one state ``(n,)``, float64 ``(n, n)``."""
        raise NotImplementedError

    def _phi_inverse(self, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    # -- design -----------------------------------------------------------------------------

    def _check_outputs(self, outputs: Sequence[int] | None) -> tuple[int, ...]:
        if outputs is None:
            raise ControlError(f"outputs: give {self.m} state indices, one per input")
        out = tuple(outputs)
        ok = len(out) == self.m and all(
            isinstance(i, (int, np.integer)) and not isinstance(i, bool) and 0 <= i < self.n
            for i in out
        )
        if not ok or len(set(out)) != len(out):
            raise ControlError(
                f"outputs must be {self.m} distinct state indices in 0..{self.n - 1} "
                f"(one per input), got {outputs!r}"
            )
        return tuple(int(i) for i in out)

    def _default_integral_pole(self, plant_poles: np.ndarray) -> complex:
        # As for one input: three times the fastest plant rate (docs/closed_loop_notes.md).
        s = np.log(np.asarray(plant_poles, dtype=complex)) / self.dt
        return complex(np.exp(3.0 * np.min(s.real) * self.dt))

    def _design(
        self,
        K: Any,  # noqa: N803
        poles: Any,
        lqr: Any,
        integral: bool | None,
        integral_pole: complex | None,
        integral_weight: float,
    ) -> tuple[np.ndarray, bool]:
        n, m, a, b = self.n, self.m, self._a, self._b
        a_aug, b_aug = augment_integral((a, b), self.c, self.dt)
        if poles is not None:
            return self._design_poles(poles, integral, integral_pole, a_aug, b_aug)
        if lqr is not None:
            return self._design_lqr(lqr, integral, integral_weight, a_aug, b_aug)
        if K is None:
            if integral:
                raise ControlError("integral action needs a design: give poles, K or lqr")
            return np.zeros((m, n + m)), False
        gain = _as_numpy(K)
        if not np.isfinite(gain).all() or gain.shape not in ((m, n), (m, n + m)):
            raise ControlError(
                f"K must be a finite ({m}, {n}) gain, or ({m}, {n + m}) with the integrators, "
                f"got shape {gain.shape}"
            )
        if gain.shape == (m, n + m):
            if integral is False:
                raise ControlError(f"a ({m}, {n + m}) K has integrator gains: integral=False")
            return gain, True
        if not integral:
            return np.hstack([gain, np.zeros((m, m))]), False
        plant = np.linalg.eigvals(a + b @ gain)
        pi = integral_pole if integral_pole is not None else self._default_integral_pole(plant)
        return place_gain((a_aug, b_aug), np.append(plant, [pi] * m)), True

    def _design_poles(
        self,
        poles: Any,
        integral: bool | None,
        integral_pole: complex | None,
        a_aug: np.ndarray,
        b_aug: np.ndarray,
    ) -> tuple[np.ndarray, bool]:
        n, m = self.n, self.m
        p = np.atleast_1d(np.asarray(poles))
        if p.shape == (n + m,):
            if integral is False:
                raise ControlError(f"{n + m} poles place the integrators: integral=False")
            return place_gain((a_aug, b_aug), p), True
        if integral is False:
            k = place_gain((self._a, self._b), p)
            return np.hstack([k, np.zeros((m, m))]), False
        if p.shape != (n,):
            raise ControlError(f"poles must be {n} (or {n + m} with the integrators) values")
        pi = integral_pole if integral_pole is not None else self._default_integral_pole(p)
        return place_gain((a_aug, b_aug), np.append(p.astype(complex), [pi] * m)), True

    def _design_lqr(
        self,
        lqr: Any,
        integral: bool | None,
        integral_weight: float,
        a_aug: np.ndarray,
        b_aug: np.ndarray,
    ) -> tuple[np.ndarray, bool]:
        n, m = self.n, self.m
        try:
            q_x, r_u = lqr
        except (TypeError, ValueError):
            raise ControlError("lqr must be a pair (Q, R)") from None
        q_x = _as_numpy(q_x)
        use_int = integral is not False
        if q_x.shape == (n + m, n + m):
            if integral is False:
                raise ControlError(f"a ({n + m}, {n + m}) Q weights the integrators")
            q_aug = q_x
        elif q_x.shape == (n, n):
            q_aug = np.zeros((n + m, n + m))
            q_aug[:n, :n] = q_x
            for i, out in enumerate(self.outputs):
                q_aug[n + i, n + i] = float(integral_weight) * q_x[out, out]
        else:
            raise ControlError(f"Q must be ({n}, {n}) or ({n + m}, {n + m}), got {q_x.shape}")
        # x - x_eq ~ J^{-1} (z - z_eq), u - u_eq ~ beta(x_eq) (v - v_eq).
        t = np.eye(n + m)
        t[:n, :n] = np.linalg.inv(self._jac)
        q_z = t.T @ q_aug @ t
        q_z = 0.5 * (q_z + q_z.T)
        r_v = self._beta_eq.T @ _input_weight(r_u, m) @ self._beta_eq
        r_v = 0.5 * (r_v + r_v.T)
        if not use_int:
            k = lqr_gain((self._a, self._b), q_z[:n, :n], r_v)
            return np.hstack([k, np.zeros((m, m))]), False
        return lqr_gain((a_aug, b_aug), q_z, r_v), True

    def _feedforward(self, z_ref: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        """Least-squares ``v`` ``(..., m)`` with ``z_next ~ A z_ref + B v``."""
        if not self.feedforward:
            return np.zeros((*np.shape(z_ref)[:-1], self.m))
        resid = z_next - z_ref @ self._a.T
        return resid @ self._b_pinv.T

    # -- running ----------------------------------------------------------------------------

    def reset(self, batch: int | None = None) -> None:
        """Clear the integrators (and :attr:`last_flags`) for ``batch`` parallel loops; with
        ``None`` the next call sets the batch size."""
        if batch is not None and not (isinstance(batch, int) and batch >= 1):
            raise ControlError(f"batch must be a positive int, got {batch!r}")
        self._q = None if batch is None else torch.zeros(batch, self.m, dtype=torch.float64)
        self.last_flags = None

    @property
    def integrator(self) -> np.ndarray | None:
        """The integrator states ``q`` ``(batch, m)`` (output-seconds), None before a call."""
        return None if self._q is None else self._q.numpy().copy()

    def _states(self, x: Any, name: str = "x") -> Tensor:
        t = torch.as_tensor(x).detach()
        if t.ndim != 2 or t.shape[1] != self.n:
            raise ControlError(f"{name} must have shape (batch, {self.n}), got {tuple(t.shape)}")
        t = t.to(device="cpu", dtype=torch.float64)
        bad = ~torch.isfinite(t).all(dim=1)
        if bool(bad.any()):
            rows = bad.nonzero().squeeze(1).tolist()[:10]
            raise ControlError(f"{name} is not finite in rows {rows} (of {t.shape[0]})")
        return t

    def _reference(self, ref: Any, batch: int) -> Tensor:
        t = torch.as_tensor(ref).detach().to(device="cpu", dtype=torch.float64)
        if t.shape == (self.n,):
            t = t[None].expand(batch, self.n)
        if t.shape != (batch, self.n):
            raise ControlError(
                f"x_ref must have shape ({self.n},) or ({batch}, {self.n}), got {tuple(t.shape)}"
            )
        return self._states(t, "x_ref")

    def _law(self, x: Tensor, x_ref: Any, x_ref_next: Any) -> tuple[Tensor, Tensor, Tensor]:
        """``(u before saturation (batch, m), beta (batch, m, m), output errors (batch, m))``."""
        batch, outs = x.shape[0], list(self.outputs)
        z = self._phi(x)
        if x_ref is None and x_ref_next is None:
            z_ref = torch.as_tensor(self.z_eq)[None]
            v_ff = torch.as_tensor(self.v_eq)[None]
            err = x[:, outs] - torch.as_tensor(self.x_eq[outs])
        else:
            ref = self._reference(self.x_eq if x_ref is None else x_ref, batch)
            ref_next = ref if x_ref_next is None else self._reference(x_ref_next, batch)
            z_ref = self._phi(ref)
            z_next = z_ref if x_ref_next is None else self._phi(ref_next)
            v_ff = torch.as_tensor(self._feedforward(z_ref.numpy(), z_next.numpy()))
            err = x[:, outs] - ref[:, outs]
        if self._q is None or not self.integral:
            self._q = torch.zeros(batch, self.m, dtype=torch.float64)
        elif self._q.shape[0] != batch:
            raise ControlError(
                f"the controller's integrators hold {self._q.shape[0]} loops but x has "
                f"{batch} rows: call reset({batch}) first"
            )
        v = v_ff + (z - z_ref) @ torch.as_tensor(self.K).T + self._q @ torch.as_tensor(self.K_i).T
        alpha, beta = self._alpha_beta(x)
        return alpha + (beta @ v[..., None])[..., 0], beta, err

    def __call__(self, x: Any, x_ref: Any = None, x_ref_next: Any = None) -> Any:
        """The inputs to hold over the next period, ``(batch, m)``.

        Args:
            x: measured states ``(batch, n)``, float64 (numpy or torch).
            x_ref: target state at this sample, ``(n,)`` or ``(batch, n)``; default
                :attr:`x_eq` (regulation).
            x_ref_next: target at the next sample (feed-forward of a moving target).
        """
        as_numpy = not isinstance(x, Tensor)
        device = None if as_numpy else x.device
        xt = self._states(x)
        with torch.no_grad():
            u_raw, beta, err = self._law(xt, x_ref, x_ref_next)
        if not bool(torch.isfinite(u_raw).all()):
            raise ControlError("the control law gave a non-finite input at a finite state")
        lo, hi = (torch.as_tensor(v) for v in self.u_bounds)
        u = torch.minimum(torch.maximum(u_raw, lo), hi)
        if self.integral:
            self._q = self._q + torch.where(
                self._winds(u_raw, beta, err, lo, hi), 0.0, self.dt * err
            )
        region = self.region
        self.last_flags = DomainFlags(
            x_outside=region.outside(xt.numpy()),
            u_outside=((u_raw.numpy() < region.u_min) | (u_raw.numpy() > region.u_max)),
            saturated=(u != u_raw).numpy(),
        )
        return u.numpy() if as_numpy else u.to(device)

    def _winds(self, u_raw: Tensor, beta: Tensor, err: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
        """``(batch, m)`` bool: integrator ``i``'s increment would push some clipped input
        further out (conditional integration)."""
        # Effect on u of integrator i's increment (sign of err_i): beta K_i[:, i] err_i.
        push = (beta @ torch.as_tensor(self.K_i)) * err[:, None, :]  # (batch, inputs, integrators)
        over = (u_raw > hi)[:, :, None] & (push > 0)
        under = (u_raw < lo)[:, :, None] & (push < 0)
        return (over | under).any(dim=1)

    def predicted_equilibrium(self) -> np.ndarray | None:
        """Where the learned linear loop without the integrators settles, mapped to ``x``
        ``(n,)``; None if ``A + B K`` has an eigenvalue at 1."""
        mat = np.eye(self.n) - self._a - self._b @ self.K
        if np.linalg.cond(mat) > 1e12:
            return None
        rhs = self._b @ (self.v_eq - self.K @ self.z_eq)
        return self._phi_inverse(np.linalg.solve(mat, rhs))

    def describe(self) -> dict[str, Any]:
        """The design as JSON-ready numbers (``u_bounds``: ``[lo (m), hi (m)]``)."""

        def bound(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "dt": self.dt,
            "x_eq": self.x_eq.tolist(),
            "outputs": list(self.outputs),
            "K": self.K.tolist(),
            "K_i": self.K_i.tolist(),
            "integral": self.integral,
            "poles": [[float(p.real), float(p.imag)] for p in np.atleast_1d(self.poles)],
            "poles_continuous": [
                [float(s.real), float(s.imag)]
                for s in np.log(np.atleast_1d(self.poles).astype(complex)) / self.dt
            ],
            "v_eq": np.asarray(self.v_eq).tolist(),
            "u_bounds": [[bound(v) for v in side] for side in self.u_bounds],
        }
