"""A sampled-data servo law through a feedback linearisation, for ``m >= 1`` inputs:
feed-forward, state feedback, integral action on the outputs, saturation with anti-windup,
trust-region flags.

For a linearisation ``z = phi(x)``, ``u = alpha(x) + beta(x) v`` with ``alpha (m,)``, an
invertible ``beta (m, m)`` and the discrete model ``z[k+1] = A z[k] + B v[k]`` with
``B (n, m)`` at period ``dt``, the law at sample ``k`` is

    ``v[k] = v_ff[k] + K (z[k] - z_ref[k]) + K_i q[k]``,            ``K (m, n)``, ``K_i (m, m)``
    ``u[k] = sat(alpha(x[k]) + beta(x[k]) v[k])``,                   saturated per input,
    ``q[k+1] = q[k] + dt (y[k] - y_ref[k])``,                        one integrator per output,

with ``z_ref = phi(x_ref)``, the outputs ``y = x[outputs]`` (one state per input: the first
state of each chain, e.g. ``x1`` for one input, the joint angles of an arm) and the
feed-forward ``v_ff = argmin_v ||z_ref[k+1] - A z_ref[k] - B v||`` (least squares: a learned
``(A, B)`` need not hold ``z_eq`` still with any ``v``, so the best-fitting ``v`` is taken and
the integrators remove what is left). For regulation ``x_ref = x_eq`` at every sample.

One input is the case ``m = 1`` of the same code: the state is kept ``(batch, m)`` inside and
squeezed only at the public edge, so a single-input controller returns ``u`` ``(batch,)``.

Why each part (measured in ``docs/closed_loop_notes.md``):

* the **feed-forward** puts the learned model's fixed point at (or nearest to) ``z_eq``
  instead of wherever ``A``'s own fixed point is;
* the **integrators** make the loop offset-free on the true plant: a model error at ``x_eq``
  acts as a constant disturbance, and an integrator of an output error cannot come to rest
  until that output sits on its target. Steady states of a plant whose outputs have full
  relative degree are fixed by the output values, so the whole state then settles at
  ``x_eq``;
* the **saturation** keeps ``u`` in the training range by default, where the model is
  evidence. Anti-windup per integrator: integrator ``i`` is frozen at a sample where its
  increment would push some clipped input further beyond its limit (conditional
  integration).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, TypedDict

import numpy as np
import torch
from torch import Tensor

from ..errors import ControlError
from .design import _as_numpy, _input_weight, augment_integral, discrete_poles, lqr_gain, place_gain
from .trust_region import DomainFlags, TrustRegion, input_bounds

__all__ = ["MultiServoController", "ServoController", "ServoDesign", "chain_outputs"]


class ServoDesign(TypedDict, total=False):
    """The design keywords every servo controller takes and passes on to
    :class:`ServoController` (their meaning and defaults are there): a subclass's
    ``**design: Unpack[ServoDesign]``."""

    poles: Sequence[complex] | np.ndarray | None
    poles_per_second: Sequence[complex] | np.ndarray | None
    lqr: tuple[Any, Any] | None
    x_eq: Any
    u_limit: Any
    integral: bool | None
    integral_pole: complex | None
    integral_weight: float
    outputs: Sequence[int] | None
    output: int | None
    feedforward: bool


def chain_outputs(indices: Sequence[int]) -> tuple[int, ...]:
    """The first state of each chain of controllability indices ``(k_1, ..., k_m)``:
    ``(0, k_1, k_1 + k_2, ...)``. Example: ``chain_outputs((2, 1)) == (0, 2)``."""
    starts, total = [], 0
    for k in indices:
        starts.append(total)
        total += int(k)
    return tuple(starts)


def _vector(value: Any, n: int, name: str) -> np.ndarray:
    out = _as_numpy(value).reshape(-1)
    if out.shape != (n,):
        raise ControlError(f"{name} must be a state of {n} values, got {out.size}")
    if not np.isfinite(out).all():
        raise ControlError(f"{name} must be finite, got {out.tolist()}")
    return out


def _bound(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


class ServoController:
    """Base of the controllers through a linearisation; subclasses supply ``phi``,
    ``alpha`` ``(batch, m)``, ``beta`` ``(batch, m, m)`` and the Jacobian of ``phi``.

    Call contract (the same for every subclass and every ``m``):

    * ``ctrl.reset(batch)`` clears the integrators for ``batch`` parallel loops (a first call
      without it starts them at zero);
    * ``u = ctrl(x)`` for float64 states ``x`` ``(batch, n)`` sampled every :attr:`dt`
      seconds returns the input to hold until the next sample: ``(batch,)`` for one input,
      ``(batch, m)`` for ``m >= 2``; a numpy array for a numpy ``x`` and a float64 tensor (on
      ``x``'s device) for a tensor. Each call is one sample: it advances the integrators. A
      non-finite or wrongly shaped ``x`` raises :class:`~flinn.errors.ControlError` before
      anything is computed. ``ctrl(x, x_ref, x_ref_next)`` tracks a moving target;
    * after each call :attr:`last_flags` says which loops left the trust region (input
      flags ``(batch,)`` for one input, ``(batch, m)`` for ``m >= 2``).

    Design (at most one of ``K``, ``poles``/``poles_per_second``, ``lqr``; none: ``K = 0``):

    * ``poles``: discrete poles; ``poles_per_second``: the same as continuous poles ``s``
      (1/s), converted once to ``exp(s dt)``. ``n`` of them place ``eig(A + B K)`` (the
      integrators then all get :attr:`integral_pole`), ``n + m`` place the whole augmented
      loop (implies ``integral``). For ``m >= 2`` a pole may repeat at most ``m`` times
      (``control.place``), so the same poles for each chain are allowed;
    * ``K``: ``(m, n)`` (integrators placed at ``integral_pole`` by keeping ``K``'s poles
      when ``integral=True``) or ``(m, n + m)`` ``[K, K_i]``;
    * ``lqr=(Q, R)``: weights on the deviation of the *original* state ``x - x_eq``
      (``Q (n, n)``, or ``(n + m, n + m)`` with the integrators last, in output-seconds;
      default integrator weight ``Q[out, out]`` times ``integral_weight``) and input
      ``u - u_eq`` (``R``: a number, ``m`` entries or ``(m, m)``), translated to ``z`` and
      ``v`` through the Jacobian of ``phi`` and ``beta`` at ``x_eq`` (so the same ``(Q, R)``
      means the same thing for any linearisation), solved by ``control.dlqr``.

    Saturation (``u_limit``): see :func:`~flinn.feedback.trust_region.input_bounds`.
    """

    def __init__(
        self,
        pair: tuple[np.ndarray, np.ndarray],
        dt: float,
        region: TrustRegion,
        K: Any = None,  # noqa: N803
        *,
        poles: Sequence[complex] | np.ndarray | None = None,
        poles_per_second: Sequence[complex] | np.ndarray | None = None,
        lqr: tuple[Any, Any] | None = None,
        x_eq: Any = None,
        u_limit: Any = None,
        integral: bool | None = None,
        integral_pole: complex | None = None,
        integral_weight: float = 1.0,
        outputs: Sequence[int] | None = None,
        output: int | None = None,
        feedforward: bool = True,
    ) -> None:
        a, b = pair
        b = b.reshape(b.shape[0], -1)
        n, m = b.shape
        self.n, self.m, self.dt = n, m, float(dt)
        self._a, self._b = a, b
        self.region = region
        poles = discrete_poles(poles, poles_per_second, self.dt)
        if sum(spec is not None for spec in (K, poles, lqr)) > 1:
            raise ControlError("give at most one of K, poles and lqr")
        self.outputs = self._check_outputs(outputs, output)
        self.x_eq = np.zeros(n) if x_eq is None else _vector(x_eq, n, "x_eq")
        self._lo, self._hi = input_bounds(u_limit, region, m)
        self.u_limit = u_limit
        self.feedforward = bool(feedforward)

        x_eq_t = torch.as_tensor(self.x_eq)[None]
        self.z_eq = self._phi(x_eq_t)[0].numpy()
        jac = self._jacobian(self.x_eq)  # d phi / d x at x_eq, (n, n)
        if not np.isfinite(jac).all() or np.linalg.cond(jac) > 1e12:
            raise ControlError("phi is not invertible at x_eq (singular Jacobian)")
        self._jac = jac
        #: Output rows in z, ``(m, n)``: y - y_eq ~ C (z - z_eq) near x_eq.
        self._c = np.linalg.solve(jac.T, np.eye(n)[list(self.outputs)].T).T
        _, beta_eq = self._alpha_beta(x_eq_t)
        self._beta_eq = beta_eq[0].numpy()

        k_full, self.integral = self._design(
            K, poles, lqr, integral, integral_pole, integral_weight
        )
        self.K = k_full[:, :n]
        self.K_i = k_full[:, n:] if self.integral else np.zeros((m, m))
        if self.integral:
            a_aug, b_aug = augment_integral((a, b), self._c, self.dt)
            self.poles = np.linalg.eigvals(a_aug + b_aug @ k_full)
        else:
            self.poles = np.linalg.eigvals(a + b @ self.K)
        self._b_pinv = np.linalg.pinv(b)  # (m, n)
        self._v_eq = self._feedforward(self.z_eq, self.z_eq)
        self._q: Tensor | None = None
        self._last_ref: tuple[bytes, Tensor] | None = None
        self.last_flags: DomainFlags | None = None

    # -- what a subclass supplies -----------------------------------------------------------

    def _phi(self, x: Tensor) -> Tensor:
        """``z = phi(x)``, float64 ``(batch, n)`` for float64 ``x`` ``(batch, n)``."""
        raise NotImplementedError

    def _alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(alpha (batch, m), beta (batch, m, m))``, float64."""
        raise NotImplementedError

    def _phi_alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(z, alpha, beta)`` at the same states, as :meth:`_phi` and :meth:`_alpha_beta`
        give them; a subclass whose two share their work computes them at once."""
        return (self._phi(x), *self._alpha_beta(x))

    def _jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d phi / d x`` at one state ``(n,)``, float64 ``(n, n)``."""
        raise NotImplementedError

    def _phi_inverse(self, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    # -- the public shapes: squeezed for one input -----------------------------------------

    def _edge(self, values: Any) -> Any:
        """``(..., m)`` as the public shape: ``(...)`` for one input."""
        return values[..., 0] if self.m == 1 else values

    @property
    def output(self) -> int:
        """The integrated output's state index (the first one for ``m >= 2``)."""
        return self.outputs[0]

    @property
    def c(self) -> np.ndarray:
        """Output rows in ``z`` near ``x_eq``: ``(n,)`` for one input, ``(m, n)`` else."""
        return self._c[0] if self.m == 1 else self._c

    @property
    def k_i(self) -> float:
        """The integrator gain of one input (``K_i[0, 0]``, 0 without integrator)."""
        return float(self.K_i[0, 0])

    @property
    def v_eq(self) -> Any:
        """The equilibrium feed-forward: a float64 scalar for one input, ``(m,)`` else."""
        return self._v_eq[0] if self.m == 1 else self._v_eq

    @property
    def u_bounds(self) -> tuple[Any, Any]:
        """The saturation ``(lo, hi)``: floats for one input, ``(m,)`` arrays else."""
        if self.m == 1:
            return float(self._lo[0]), float(self._hi[0])
        return self._lo, self._hi

    # -- design -----------------------------------------------------------------------------

    def _check_outputs(self, outputs: Any, output: int | None) -> tuple[int, ...]:
        if output is not None:
            if outputs is not None:
                raise ControlError("give outputs or output, not both")
            outputs = (output,)
        if outputs is None:
            if self.m > 1:
                raise ControlError(f"outputs: give {self.m} state indices, one per input")
            outputs = (0,)
        out = (outputs,) if isinstance(outputs, (int, np.integer)) else tuple(outputs)
        ok = len(out) == self.m and all(
            isinstance(i, (int, np.integer)) and not isinstance(i, bool) and 0 <= i < self.n
            for i in out
        )
        if not ok or len(set(out)) != len(out):
            if self.m == 1:
                raise ControlError(
                    f"output must be a state index in 0..{self.n - 1}, got {outputs!r}"
                )
            raise ControlError(
                f"outputs must be {self.m} distinct state indices in 0..{self.n - 1} "
                f"(one per input), got {outputs!r}"
            )
        return tuple(int(i) for i in out)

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
        """``([K, K_i] (m, n + m), integral)`` for the one design given."""
        n, m, a, b = self.n, self.m, self._a, self._b
        a_aug, b_aug = augment_integral((a, b), self._c, self.dt)
        if poles is not None:
            return self._design_poles(poles, integral, integral_pole, a_aug, b_aug)
        if lqr is not None:
            return self._design_lqr(lqr, integral, integral_weight, a_aug, b_aug)
        if K is None:
            if integral:
                raise ControlError("integral action needs a design: give poles, K or lqr")
            return np.zeros((m, n + m)), False
        gain = _as_numpy(K)
        if gain.ndim == 1 and m == 1:
            gain = gain[None, :]
        if not np.isfinite(gain).all() or gain.shape not in ((m, n), (m, n + m)):
            with_int = "the integrator" if m == 1 else "the integrators"
            raise ControlError(
                f"K must be a finite ({m}, {n}) gain, or ({m}, {n + m}) with {with_int}, "
                f"got shape {gain.shape}"
            )
        if gain.shape == (m, n + m):
            if integral is False:
                raise ControlError(f"a ({m}, {n + m}) K has integrator gains: integral=False")
            return gain, True
        if not integral:
            return np.hstack([gain, np.zeros((m, m))]), False
        # Keep K's plant poles, add the integrators'.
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
            with_int = "the integrator" if m == 1 else "the integrators"
            raise ControlError(f"poles must be {n} (or {n + m} with {with_int}) values")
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
        # x - x_eq ~ J^{-1} (z - z_eq), u - u_eq ~ beta(x_eq) (v - v_eq): the same cost in
        # the linearisation's coordinates.
        t = np.eye(n + m)
        t[:n, :n] = np.linalg.inv(self._jac)
        q_z = t.T @ q_aug @ t
        q_z = 0.5 * (q_z + q_z.T)
        r_a = _as_numpy(r_u)
        if m == 1 and (r_a.size != 1 or not (np.isfinite(r_a).all() and r_a.item() > 0)):
            shown = f"{r_a.item():g}" if r_a.size == 1 else f"shape {r_a.shape}"
            raise ControlError(f"R must be one positive number (one input), got {shown}")
        r_v = self._beta_eq.T @ _input_weight(r_a, m) @ self._beta_eq
        r_v = 0.5 * (r_v + r_v.T)
        if integral is False:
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
        self._last_ref = None
        self.last_flags = None

    @property
    def integrator(self) -> np.ndarray | None:
        """The integrator states ``q`` (output-seconds): ``(batch,)`` for one input,
        ``(batch, m)`` else; None before a call."""
        return None if self._q is None else self._edge(self._q.numpy().copy())

    def unsaturated_input(self, x: Any, q: Any) -> np.ndarray:
        """The law's input before saturation at states ``x`` ``(batch, n)`` with integrator
        values ``q`` (``(batch,)`` for one input, ``(batch, m)`` else), regulating to
        :attr:`x_eq`; the integrators and the flags are left as they were (for linearizing
        the loop on a plant, see :func:`flinn.evaluation.plant_poles.plant_loop_poles`)."""
        xt = self._states(x)
        qt = torch.as_tensor(np.asarray(q, dtype=np.float64))
        want = (xt.shape[0],) if self.m == 1 else (xt.shape[0], self.m)
        if tuple(qt.shape) != want and not (self.m == 1 and qt.numel() == xt.shape[0]):
            raise ControlError(f"q must have shape {want}, got {tuple(qt.shape)}")
        saved = self._q
        self._q = qt.reshape(xt.shape[0], self.m) if self.integral else None
        try:
            with torch.no_grad():
                u_raw, _, _ = self._law(xt, None, None)
        finally:
            self._q = saved
        return self._edge(u_raw.numpy().copy())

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

    def _reference_phi(self, ref: Tensor) -> Tensor:
        """``phi(ref)``, kept for the next call: a tracking loop asks at each sample for the
        reference of the last one's next sample."""
        key = ref.numpy().tobytes()
        if self._last_ref is None or self._last_ref[0] != key:
            self._last_ref = (key, self._phi(ref))
        return self._last_ref[1]

    def _law(self, x: Tensor, x_ref: Any, x_ref_next: Any) -> tuple[Tensor, Tensor, Tensor]:
        """``(u before saturation (batch, m), beta (batch, m, m), output errors (batch, m))``."""
        batch, outs = x.shape[0], list(self.outputs)
        z, alpha, beta = self._phi_alpha_beta(x)
        if x_ref is None and x_ref_next is None:
            z_ref = torch.as_tensor(self.z_eq)[None]
            v_ff = torch.as_tensor(self._v_eq)[None]
            err = x[:, outs] - torch.as_tensor(self.x_eq[outs])
        else:
            ref = self._reference(self.x_eq if x_ref is None else x_ref, batch)
            ref_next = ref if x_ref_next is None else self._reference(x_ref_next, batch)
            z_ref = self._reference_phi(ref)
            z_next = z_ref if x_ref_next is None else self._reference_phi(ref_next)
            v_ff = torch.as_tensor(self._feedforward(z_ref.numpy(), z_next.numpy()))
            err = x[:, outs] - ref[:, outs]
        if self._q is None or not self.integral:
            self._q = torch.zeros(batch, self.m, dtype=torch.float64)
        elif self._q.shape[0] != batch:
            held = "integrator holds" if self.m == 1 else "integrators hold"
            raise ControlError(
                f"the controller's {held} {self._q.shape[0]} loops but x has "
                f"{batch} rows: call reset({batch}) first"
            )
        v = v_ff + (z - z_ref) @ torch.as_tensor(self.K).T + self._q @ torch.as_tensor(self.K_i).T
        return alpha + (beta @ v[..., None])[..., 0], beta, err

    def __call__(self, x: Any, x_ref: Any = None, x_ref_next: Any = None) -> Any:
        """The input to hold over the next period, ``(batch,)`` for one input and
        ``(batch, m)`` for ``m >= 2``; see the class docstring.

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
        lo, hi = torch.as_tensor(self._lo), torch.as_tensor(self._hi)
        u = torch.minimum(torch.maximum(u_raw, lo), hi)
        if self.integral:
            self._q = self._q + torch.where(
                self._winds(u_raw, beta, err, lo, hi), 0.0, self.dt * err
            )
        region = self.region
        raw = u_raw.numpy()
        self.last_flags = DomainFlags(
            x_outside=region.outside(xt.numpy()),
            u_outside=self._edge((raw < region.u_min) | (raw > region.u_max)),
            saturated=self._edge((u != u_raw).numpy()),
        )
        u = self._edge(u)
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
        """Where the learned linear loop *without* the integrators settles, ``z*`` with
        ``(I - A - B K) z* = B (v_eq - K z_eq)``, mapped to ``x`` (``(n,)``); None if
        ``A + B K`` has an eigenvalue at 1. Far from :attr:`x_eq` means the model cannot
        hold ``x_eq`` still (the integrators have that much to remove)."""
        mat = np.eye(self.n) - self._a - self._b @ self.K
        if np.linalg.cond(mat) > 1e12:
            return None
        rhs = self._b @ (self._v_eq - self.K @ self.z_eq)
        return self._phi_inverse(np.linalg.solve(mat, rhs))

    def describe(self) -> dict[str, Any]:
        """The design as JSON-ready numbers, with the poles both discrete and continuous
        (1/s). One input: ``k_i``, ``v_eq`` a number, ``u_bounds`` ``[lo, hi]``; ``m >= 2``:
        ``outputs``, ``K_i``, ``v_eq`` ``(m,)``, ``u_bounds`` ``[lo (m), hi (m)]``."""
        poles = np.atleast_1d(self.poles)
        out: dict[str, Any] = {"dt": self.dt, "x_eq": self.x_eq.tolist()}
        if self.m > 1:
            out["outputs"] = list(self.outputs)
        out["K"] = self.K.tolist()
        out["K_i" if self.m > 1 else "k_i"] = self.K_i.tolist() if self.m > 1 else self.k_i
        out["integral"] = self.integral
        out["poles"] = [[float(p.real), float(p.imag)] for p in poles]
        out["poles_continuous"] = [
            [float(s.real), float(s.imag)] for s in np.log(poles.astype(complex)) / self.dt
        ]
        if self.m > 1:
            out["v_eq"] = self._v_eq.tolist()
            out["u_bounds"] = [[_bound(v) for v in side] for side in (self._lo, self._hi)]
        else:
            out["v_eq"] = float(self._v_eq[0])
            out["u_bounds"] = [_bound(float(v[0])) for v in (self._lo, self._hi)]
        return out


#: The ``m >= 2`` spelling of :class:`ServoController` (one class for every ``m``).
MultiServoController = ServoController
