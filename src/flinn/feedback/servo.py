"""A sampled-data servo law through a feedback linearisation: feed-forward, state feedback,
integral action on the output, saturation with anti-windup, trust-region flags.

For any linearisation ``z = phi(x)``, ``u = alpha(x) + beta(x) v`` with the discrete linear
model ``z[k+1] = A z[k] + B v[k]`` at period ``dt``, the law at sample ``k`` is

    ``v[k] = v_ff[k] + K (z[k] - z_ref[k]) + k_i q[k]``,
    ``u[k] = sat(alpha(x[k]) + beta(x[k]) v[k])``,
    ``q[k+1] = q[k] + dt (y[k] - y_ref[k])``  (frozen while saturation would wind it up),

with ``z_ref = phi(x_ref)``, ``y`` the output component of ``x`` (default ``x1``) and the
feed-forward ``v_ff = argmin_v ||z_ref[k+1] - A z_ref[k] - B v||`` (least squares: a learned
``(A, B)`` need not hold ``z_eq`` still with any ``v``, so the best-fitting ``v`` is taken and
the integrator removes what is left). For regulation ``x_ref = x_eq`` at every sample.

Why each part (measured in ``docs/closed_loop_notes.md``):

* the **feed-forward** puts the learned model's fixed point at (or nearest to) ``z_eq``
  instead of wherever ``A``'s own fixed point is;
* the **integrator** is what makes the loop offset-free on the true plant: a model error at
  ``x_eq`` acts as a constant disturbance, and an integrator of the output error cannot
  come to rest until the output sits on its target. Steady states of a plant whose output
  has relative degree ``n`` are fixed by the output value, so the whole state then settles
  at ``x_eq``;
* the **saturation** keeps ``u`` in the training range by default, where the model is
  evidence; conditional integration stops the integrator from winding up while it binds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import ControlError
from .design import _as_numpy, augment_integral, lqr_gain, place_gain
from .trust_region import DomainFlags, TrustRegion, input_bounds

__all__ = ["ServoController"]


def _vector(value: Any, n: int, name: str) -> np.ndarray:
    out = _as_numpy(value).reshape(-1)
    if out.shape != (n,):
        raise ControlError(f"{name} must be a state of {n} values, got {out.size}")
    if not np.isfinite(out).all():
        raise ControlError(f"{name} must be finite, got {out.tolist()}")
    return out


class ServoController:
    """Base of the controllers through a linearisation; subclasses supply ``phi``, ``alpha``,
    ``beta`` and the Jacobian of ``phi`` (all float64, batched).

    Call contract (the same for every subclass):

    * ``ctrl.reset(batch)`` clears the integrator for ``batch`` parallel loops (a first call
      without it starts them at zero);
    * ``u = ctrl(x)`` for float64 states ``x`` ``(batch, n)`` sampled every :attr:`dt`
      seconds returns the input ``(batch,)`` to hold until the next sample, a numpy array
      for a numpy ``x`` and a float64 tensor (on ``x``'s device) for a tensor. Each call is
      one sample: it advances the integrator. A non-finite or wrongly shaped ``x`` raises
      :class:`~flinn.errors.ControlError` before anything is computed;
    * after each call :attr:`last_flags` says which loops left the trust region.

    Design (exactly one of ``K``, ``poles``, ``lqr``; none gives ``K = 0``):

    * ``poles``: discrete poles. ``n`` of them place ``eig(A + B K)``; with ``integral`` the
      integrator gets :attr:`integral_pole` (default: see ``integral_pole``). ``n + 1``
      poles place the whole augmented loop (implies ``integral``);
    * ``K``: ``(1, n)`` (no integrator unless ``integral=True``, then ``k_i`` is placed at
      ``integral_pole`` by keeping ``K``'s poles), or ``(1, n + 1)`` ``[K, k_i]``;
    * ``lqr=(Q, R)``: weights on the deviation of the *original* state ``x - x_eq`` and input
      ``u - u_eq``, translated to ``z`` and ``v`` through the Jacobian of ``phi`` and
      ``beta`` at ``x_eq`` (so the same ``(Q, R)`` means the same thing for any
      linearisation); ``Q`` ``(n, n)`` or ``(n + 1, n + 1)`` (last: the integrator of the
      output error, in output-seconds; default weight ``Q[out, out]`` times
      ``integral_weight``), solved by ``control.dlqr`` on the augmented pair.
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
        u_limit: float | Sequence[float] | None = None,
        integral: bool | None = None,
        integral_pole: complex | None = None,
        integral_weight: float = 1.0,
        output: int = 0,
        feedforward: bool = True,
    ) -> None:
        a, b = pair
        n = a.shape[0]
        self.n, self.dt = n, float(dt)
        self._a, self._b = a, b
        self.region = region
        if sum(spec is not None for spec in (K, poles, lqr)) > 1:
            raise ControlError("give at most one of K, poles and lqr")
        if not (isinstance(output, int) and 0 <= output < n):
            raise ControlError(f"output must be a state index in 0..{n - 1}, got {output!r}")
        self.output = output
        self.x_eq = np.zeros(n) if x_eq is None else _vector(x_eq, n, "x_eq")
        self.u_bounds = input_bounds(u_limit, region)
        self.u_limit = u_limit
        self.feedforward = bool(feedforward)

        x_eq_t = torch.as_tensor(self.x_eq)[None]
        self.z_eq = self._phi(x_eq_t)[0].numpy()
        jac = self._jacobian(self.x_eq)  # d phi / d x at x_eq, (n, n)
        if not np.isfinite(jac).all() or np.linalg.cond(jac) > 1e12:
            raise ControlError("phi is not invertible at x_eq (singular Jacobian)")
        self._jac = jac
        #: Output row in z: y - y_eq ~ c (z - z_eq) near x_eq.
        self.c = np.linalg.solve(jac.T, np.eye(n)[output])
        _, beta_eq = self._alpha_beta(x_eq_t)
        self._beta_eq = float(beta_eq[0])

        k_full, self.integral = self._design(
            K, poles, lqr, integral, integral_pole, integral_weight
        )
        self.K = k_full[:, :n]
        self.k_i = float(k_full[0, n]) if self.integral else 0.0
        if self.integral:
            a_aug, b_aug = augment_integral((a, b), self.c, self.dt)
            self.poles = np.linalg.eigvals(a_aug + b_aug @ k_full)
        else:
            self.poles = np.linalg.eigvals(a + b @ self.K)
        self._b_pinv = np.linalg.pinv(b)  # (1, n)
        self.v_eq = self._feedforward(self.z_eq, self.z_eq)
        self._q: Tensor | None = None
        self.last_flags: DomainFlags | None = None

    # -- what a subclass supplies -----------------------------------------------------------

    def _phi(self, x: Tensor) -> Tensor:
        """``z = phi(x)``, float64 ``(batch, n)`` for float64 ``x`` ``(batch, n)``."""
        raise NotImplementedError

    def _alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(alpha(x), beta(x))``, float64 ``(batch,)`` each."""
        raise NotImplementedError

    def _jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d phi / d x`` at one state ``(n,)``, float64 ``(n, n)``."""
        raise NotImplementedError

    # -- design -----------------------------------------------------------------------------

    def _default_integral_pole(self, plant_poles: np.ndarray) -> complex:
        # Three times the fastest plant rate. Measured on C1 (docs/closed_loop_notes.md): an
        # integrator as slow as the plant poles leaves a slow tail that sets the settling
        # time and the offset at 5 s; -12 to -15 /s with plant poles -3, -4 halved the
        # offset and cut the median settling time by a quarter, and the anti-windup keeps
        # the overshoot under saturation small.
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
        n, a, b = self.n, self._a, self._b
        a_aug, b_aug = augment_integral((a, b), self.c, self.dt)
        if poles is not None:
            p = np.atleast_1d(np.asarray(poles))
            if p.shape == (n + 1,):
                if integral is False:
                    raise ControlError(f"{n + 1} poles place an integrator: integral=False")
                return place_gain((a_aug, b_aug), p), True
            if integral is False:
                return place_gain((a, b), p), False
            if p.shape != (n,):
                raise ControlError(f"poles must be {n} (or {n + 1} with the integrator) values")
            pi = integral_pole if integral_pole is not None else self._default_integral_pole(p)
            return place_gain((a_aug, b_aug), np.append(p.astype(complex), pi)), True
        if lqr is not None:
            try:
                q_x, r_u = lqr
            except (TypeError, ValueError):
                raise ControlError("lqr must be a pair (Q, R)") from None
            q_x = _as_numpy(q_x)
            use_int = integral is not False
            if q_x.shape == (n + 1, n + 1):
                if integral is False:
                    raise ControlError(f"a ({n + 1}, {n + 1}) Q weights an integrator")
                q_aug = q_x
            elif q_x.shape == (n, n):
                q_aug = np.zeros((n + 1, n + 1))
                q_aug[:n, :n] = q_x
                q_aug[n, n] = float(integral_weight) * q_x[self.output, self.output]
            else:
                raise ControlError(f"Q must be ({n}, {n}) or ({n + 1}, {n + 1}), got {q_x.shape}")
            # x - x_eq ~ J^{-1} (z - z_eq), u - u_eq ~ beta(x_eq) (v - v_eq): the same cost in
            # the linearisation's coordinates.
            t = np.eye(n + 1)
            t[:n, :n] = np.linalg.inv(self._jac)
            q_z = t.T @ q_aug @ t
            q_z = 0.5 * (q_z + q_z.T)
            r_u = _as_numpy(r_u)
            if r_u.size != 1 or not (np.isfinite(r_u).all() and r_u.item() > 0):
                shown = f"{r_u.item():g}" if r_u.size == 1 else f"shape {r_u.shape}"
                raise ControlError(f"R must be one positive number (one input), got {shown}")
            r_v = r_u.reshape(1) * self._beta_eq**2
            if not use_int:
                return lqr_gain((a, b), q_z[:n, :n], r_v), False
            return lqr_gain((a_aug, b_aug), q_z, r_v), True
        if K is None:
            if integral:
                raise ControlError("integral action needs a design: give poles, K or lqr")
            return np.zeros((1, n + 1)), False
        gain = _as_numpy(K)
        if gain.ndim == 1:
            gain = gain[None, :]
        if not np.isfinite(gain).all() or gain.shape not in ((1, n), (1, n + 1)):
            raise ControlError(
                f"K must be a finite (1, {n}) gain, or (1, {n + 1}) with the integrator, "
                f"got shape {gain.shape}"
            )
        if gain.shape == (1, n + 1):
            if integral is False:
                raise ControlError(f"a (1, {n + 1}) K has an integrator gain: integral=False")
            return gain, True
        if not integral:
            return np.hstack([gain, np.zeros((1, 1))]), False
        # Keep K's plant poles, add the integrator's.
        plant = np.linalg.eigvals(a + b @ gain)
        pi = integral_pole if integral_pole is not None else self._default_integral_pole(plant)
        return place_gain((a_aug, b_aug), np.append(plant, pi)), True

    def _feedforward(self, z_ref: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        """Least-squares ``v`` with ``z_next ~ A z_ref + B v``, rows of ``(batch, n)`` or one
        ``(n,)``."""
        if not self.feedforward:
            return np.zeros(np.shape(z_ref)[:-1])
        resid = z_next - z_ref @ self._a.T
        return resid @ self._b_pinv[0]

    # -- running ----------------------------------------------------------------------------

    def reset(self, batch: int | None = None) -> None:
        """Clear the integrator (and :attr:`last_flags`) for ``batch`` parallel loops; with
        ``None`` the next call sets the batch size."""
        if batch is not None and not (isinstance(batch, int) and batch >= 1):
            raise ControlError(f"batch must be a positive int, got {batch!r}")
        self._q = None if batch is None else torch.zeros(batch, dtype=torch.float64)
        self.last_flags = None

    def unsaturated_input(self, x: Any, q: Any) -> np.ndarray:
        """The law's input before saturation at states ``x`` ``(batch, n)`` with integrator
        values ``q`` ``(batch,)``, regulating to :attr:`x_eq`; the integrator and the flags
        are left as they were (for linearizing the loop on a plant, see
        :func:`flinn.evaluation.plant_poles.plant_loop_poles`)."""
        xt = self._states(x)
        qt = torch.as_tensor(np.asarray(q, dtype=np.float64)).reshape(-1)
        if qt.shape[0] != xt.shape[0]:
            raise ControlError(f"q must have shape ({xt.shape[0]},), got {tuple(qt.shape)}")
        saved = self._q
        self._q = qt if self.integral else None
        try:
            with torch.no_grad():
                u_raw, _, _ = self._law(xt, None, None)
        finally:
            self._q = saved
        return u_raw.numpy().copy()

    @property
    def integrator(self) -> np.ndarray | None:
        """The integrator states ``q`` ``(batch,)`` (output-seconds), None before a call."""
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

    def _reference(self, ref: Any, batch: int, name: str) -> Tensor:
        if ref is None:
            return torch.as_tensor(self.x_eq)[None].expand(batch, self.n)
        t = torch.as_tensor(ref).detach().to(device="cpu", dtype=torch.float64)
        if t.shape == (self.n,):
            t = t[None].expand(batch, self.n)
        if t.shape != (batch, self.n):
            raise ControlError(
                f"{name} must have shape ({self.n},) or ({batch}, {self.n}), got {tuple(t.shape)}"
            )
        return self._states(t, name)

    def _law(self, x: Tensor, x_ref: Any, x_ref_next: Any) -> tuple[Tensor, Tensor, Tensor]:
        """``(u before saturation, beta, output error)``, float64 ``(batch,)`` each."""
        batch = x.shape[0]
        z = self._phi(x)
        if x_ref is None and x_ref_next is None:
            z_ref = torch.as_tensor(self.z_eq)[None]
            v_ff = torch.as_tensor(self.v_eq).reshape(1)
            y_ref = float(self.x_eq[self.output])
            err = x[:, self.output] - y_ref
        else:
            ref = self._reference(x_ref, batch, "x_ref")
            ref_next = ref if x_ref_next is None else self._reference(x_ref_next, batch, "x_ref")
            z_ref = self._phi(ref)
            z_next = z_ref if x_ref_next is None else self._phi(ref_next)
            v_ff = torch.as_tensor(self._feedforward(z_ref.numpy(), z_next.numpy()))
            err = x[:, self.output] - ref[:, self.output]
        if self._q is None or not self.integral:
            self._q = torch.zeros(batch, dtype=torch.float64)
        elif self._q.shape[0] != batch:
            raise ControlError(
                f"the controller's integrator holds {self._q.shape[0]} loops but x has "
                f"{batch} rows: call reset({batch}) first"
            )
        v = v_ff + (z - z_ref) @ torch.as_tensor(self.K[0]) + self.k_i * self._q
        alpha, beta = self._alpha_beta(x)
        return alpha + beta * v, beta, err

    def __call__(self, x: Any, x_ref: Any = None, x_ref_next: Any = None) -> Any:
        """The input to hold over the next period, ``(batch,)``; see the class docstring.

        Args:
            x: measured states ``(batch, n)``, float64 (numpy or torch).
            x_ref: target state at this sample, ``(n,)`` or ``(batch, n)``; default
                :attr:`x_eq` (regulation).
            x_ref_next: target at the next sample, for the feed-forward of a moving target
                (tracking); default ``x_ref``.
        """
        as_numpy = not isinstance(x, Tensor)
        device = None if as_numpy else x.device
        xt = self._states(x)
        with torch.no_grad():
            u_raw, beta, err = self._law(xt, x_ref, x_ref_next)
        if not bool(torch.isfinite(u_raw).all()):
            raise ControlError("the control law gave a non-finite input at a finite state")
        lo, hi = self.u_bounds
        u = u_raw.clamp(lo, hi)
        saturated = u != u_raw
        if self.integral:
            # Conditional integration: where the input is clipped, integrate only if that
            # moves u back towards the admissible range.
            push = beta * self.k_i * err
            wind = ((u_raw > hi) & (push > 0)) | ((u_raw < lo) & (push < 0))
            self._q = self._q + torch.where(wind, 0.0, self.dt * err)
        region = self.region
        self.last_flags = DomainFlags(
            x_outside=region.outside(xt.numpy()),
            u_outside=((u_raw < region.u_min) | (u_raw > region.u_max)).numpy(),
            saturated=saturated.numpy(),
        )
        if as_numpy:
            return u.numpy()
        return u.to(device)

    def predicted_equilibrium(self) -> np.ndarray | None:
        """Where the learned linear loop *without* the integrator settles, ``z*`` with
        ``(I - A - B K) z* = B (v_eq - K z_eq)``, mapped to ``x`` (``(n,)``); None if
        ``A + B K`` has an eigenvalue at 1. Far from :attr:`x_eq` means the model cannot
        hold ``x_eq`` still (the integrator has that much to remove)."""
        m = np.eye(self.n) - self._a - self._b @ self.K
        if np.linalg.cond(m) > 1e12:
            return None
        rhs = (self._b @ (np.atleast_1d(self.v_eq) - self.K @ self.z_eq)).reshape(-1)
        return self._phi_inverse(np.linalg.solve(m, rhs))

    def _phi_inverse(self, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """The design as JSON-ready numbers."""
        return {
            "dt": self.dt,
            "x_eq": self.x_eq.tolist(),
            "K": self.K.tolist(),
            "k_i": self.k_i,
            "integral": self.integral,
            "poles": [[float(p.real), float(p.imag)] for p in np.atleast_1d(self.poles)],
            "poles_continuous": [
                [float(s.real), float(s.imag)]
                for s in np.log(np.atleast_1d(self.poles).astype(complex)) / self.dt
            ],
            "v_eq": float(np.atleast_1d(self.v_eq)[0]),
            "u_bounds": [
                v if math.isfinite(v) else None for v in (float(x) for x in self.u_bounds)
            ],
        }
