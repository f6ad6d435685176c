"""Linear design on a learned pair (A, B): pole placement, continuous-to-discrete poles.

A learned :class:`~flinn.models.FLNet` turns the unknown system into the *discrete* linear
system ``z[k+1] = A z[k] + B v[k]`` at the model's sampling period ``dt``. A state feedback
designed for ``(A, B)`` becomes, through ``u = alpha(x) + beta(x) v``, the paper's law

    ``u = alpha(x) + beta(x) K (phi(x) - phi(x_eq))``.

Conventions:

* **Sign.** flinn's gain acts as ``v = K (z - z_eq)`` and places ``eig(A + B K)``.
  python-control's ``place`` returns ``K_pc`` with ``eig(A - B K_pc)``; :func:`place_gain`
  returns ``K = -K_pc``.
* **Discrete poles.** Poles are discrete-time eigenvalues (inside the unit circle for
  stability); :func:`poles_from_continuous` maps continuous-time poles ``s`` (1/s) to
  ``exp(s dt)``. The controllers take either (``poles=`` discrete, ``poles_per_second=``
  continuous) and convert once, at their edge (:func:`discrete_poles`).
* **Sampled data.** Because ``(A, B)`` is discrete at ``dt``, the controller is a
  sampled-data controller: ``u`` is computed from the state sampled at ``k dt`` and held
  constant (zero-order hold) until ``(k + 1) dt``. Evaluating it continuously, or at
  another period, is a different closed loop from the one the poles were placed for;
  :func:`flinn.evaluation.closed_loop.simulate_closed_loop` applies it the intended way.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import ControlError

__all__ = [
    "augment_integral",
    "controllability_rank",
    "discrete_poles",
    "lqr_gain",
    "place_gain",
    "poles_from_continuous",
]

# Two requested poles closer than this (relative to 1) are treated as repeated, and a pole
# with |Im p| below it as real.
_POLE_TOL = 1e-10
# Largest accepted error in the closed-loop characteristic-polynomial coefficients.
# Coefficients, unlike the eigenvalues of a nearly defective matrix, are well conditioned,
# so a miss here means the pair is (numerically) uncontrollable, not rounding.
_POLY_TOL = 1e-6


def _as_numpy(a: Any) -> np.ndarray:
    if isinstance(a, Tensor):
        a = a.detach().cpu().to(torch.float64).numpy()
    return np.asarray(a, dtype=np.float64)


def _pair(model_or_AB: Any) -> tuple[np.ndarray, np.ndarray]:  # noqa: N803
    """Float64 ``(A, B)`` of shapes ``(n, n)`` and ``(n, m)`` (``m >= 1`` inputs; a 1-D ``B``
    is one input) from a model, a ``control.StateSpace`` or an ``(A, B)`` pair."""
    if hasattr(model_or_AB, "A") and hasattr(model_or_AB, "B"):
        dt = getattr(model_or_AB, "dt", None)
        if dt is not None and (dt is True or dt == 0):
            # A continuous (dt = 0) or unspecified-period (True) StateSpace: the poles
            # would mean something else.
            raise ControlError(
                f"model_or_AB must be discrete-time with a known sampling period, got dt = {dt!r}"
            )
        with torch.no_grad():
            a, b = model_or_AB.A, model_or_AB.B
    else:
        try:
            a, b = model_or_AB
        except (TypeError, ValueError):
            raise ControlError(
                "model_or_AB must be an FLNet, a discrete control.StateSpace or a pair (A, B), "
                f"got {type(model_or_AB).__name__}"
            ) from None
    a, b = _as_numpy(a), _as_numpy(b)
    if b.ndim == 1:
        b = b[:, None]
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ControlError(f"A must be a square (n, n) matrix, got shape {a.shape}")
    if b.ndim != 2 or b.shape[0] != a.shape[0] or not 1 <= b.shape[1] <= a.shape[0]:
        raise ControlError(
            f"B must have shape ({a.shape[0]}, m) with 1 <= m <= {a.shape[0]} inputs, "
            f"got shape {b.shape}"
        )
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ControlError("A and B must be finite")
    return a, b


def _check_poles(poles: Sequence[complex] | np.ndarray, n: int, allow_unstable: bool) -> np.ndarray:
    """Validated discrete poles ``(n,)``: conjugate pairs made exact, real dtype if all real."""
    p = np.atleast_1d(np.asarray(poles)).astype(np.complex128)
    if p.ndim != 1 or p.shape[0] != n:
        raise ControlError(f"poles must be {n} values (one per state), got shape {p.shape}")
    if not np.isfinite(p).all():
        raise ControlError("poles must be finite")
    p = np.where(np.abs(p.imag) <= _POLE_TOL * (1.0 + np.abs(p)), p.real + 0j, p)
    unmatched = [i for i in range(n) if p[i].imag != 0]
    while unmatched:
        i = unmatched.pop(0)
        partners = [j for j in unmatched if abs(p[j] - np.conj(p[i])) <= 1e-9 * (1 + abs(p[i]))]
        if not partners:
            raise ControlError(
                f"poles: complex pole {p[i]:.6g} has no conjugate partner "
                "(complex poles must come in conjugate pairs)"
            )
        j = partners[0]
        unmatched.remove(j)
        p[j] = np.conj(p[i])  # exact pairs: the gain is then real
    radius = np.abs(p)
    if (radius >= 1.0).any():
        message = (
            f"poles must lie inside the unit circle (discrete time), got |p| = "
            f"{radius.max():.6g}; for continuous-time poles use poles_from_continuous"
        )
        if not allow_unstable:
            raise ControlError(message)
        warnings.warn(message, stacklevel=3)
    return p.real.copy() if (p.imag == 0).all() else p


def _has_repeats(p: np.ndarray) -> bool:
    diff = np.abs(p[:, None] - p[None, :]) + np.eye(len(p))
    return bool((diff <= _POLE_TOL * (1.0 + np.abs(p)[:, None])).any())


def _multiplicity(p: np.ndarray) -> int:
    """The largest number of requested poles at one location (within :data:`_POLE_TOL`)."""
    same = np.abs(p[:, None] - p[None, :]) <= _POLE_TOL * (1.0 + np.abs(p)[:, None])
    return int(same.sum(axis=1).max())


def _place_multi(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """python-control's ``K_pc`` (m, n) for ``eig(A - B K_pc) = p`` with ``m >= 2`` inputs.

    ``control.place`` (Tits-Yang, robust eigenvectors) takes every pole set in which no pole
    repeats more than ``rank(B)`` times. That covers a decoupled design on a block chain,
    each chain the same poles (e.g. ``(-3, -4)`` per joint of an arm: each pole twice for two
    inputs), for which it returns the decoupled gain. ``place_varga`` would take any
    multiplicity but needs slycot, and Ackermann's formula exists for one input only; more
    repeats than ``rank(B)`` are refused with a line saying so.
    """
    import control

    rank = int(np.linalg.matrix_rank(b))
    if _multiplicity(p) > rank:
        raise ControlError(
            f"poles: a pole repeated {_multiplicity(p)} times cannot be placed with "
            f"rank(B) = {rank} (control.place allows at most rank(B) repeats); "
            "spread the poles slightly"
        )
    return control.place(a, b, p)


def _refuse_unconverged(caught: list[warnings.WarningMessage]) -> None:
    """Raise on SciPy's "Convergence was not reached" from ``place_poles`` (a design that
    would run with badly conditioned eigenvectors: on a learned model usually a nearly
    uncontrollable pair, e.g. integrators on the wrong states); pass other warnings on."""
    for w in caught:
        text = " ".join(str(w.message).split())
        if "convergence was not reached" in text.lower():
            raise ControlError(
                f"pole placement did not converge ({text}): the loop's eigenvectors are badly "
                "conditioned; check that the integrated outputs are the right states, or "
                "move the poles"
            )
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def place_gain(
    model_or_AB: Any,  # noqa: N803
    poles: Sequence[complex] | np.ndarray,
    allow_unstable: bool = False,
) -> np.ndarray:
    """State-feedback gain ``K`` with ``eig(A + B K) = poles`` for the discrete pair ``(A, B)``.

    flinn's convention is ``v = K (z - z_eq)``, so the closed loop of the learned linear
    model is ``z[k+1] = (A + B K) z[k] - B K z_eq``. (python-control's ``place`` returns
    ``K_pc`` for ``A - B K_pc``; this is ``-K_pc``.) For one input, distinct poles use
    ``control.place`` (Tits-Yang via SciPy); repeated poles, which it refuses for one input,
    use ``control.acker`` (Ackermann's formula, exact for one input). For ``m >= 2`` inputs
    ``control.place`` takes every pole set in which no pole repeats more than ``rank(B)``
    times (see ``_place_multi``).

    Args:
        model_or_AB: an :class:`~flinn.models.FLNet` (its learned ``A``, ``B``), a discrete
            ``control.StateSpace`` or a pair ``(A, B)`` of shapes ``(n, n)``, ``(n, m)``.
        poles: ``n`` discrete-time closed-loop poles; complex ones in conjugate pairs,
            ``|p| < 1`` for a stable closed loop.
        allow_unstable: accept ``|p| >= 1`` with a warning instead of an error.

    Returns:
        ``K``, float64 ``(m, n)`` (``(1, n)`` for one input).

    Raises:
        ControlError: wrong number of poles, unpaired complex poles, ``|p| >= 1``, a
            malformed pair, a pole repeated more than ``rank(B)`` times (``m >= 2``), a
            pair that is not (numerically) controllable, or a placement that SciPy reports
            as not converged (an error, not a warning: the loop would not be the designed
            one to trust).

    Example:
        >>> import numpy as np
        >>> from flinn.models import brunovsky_zoh
        >>> A, B = brunovsky_zoh(2, 0.01)
        >>> K = place_gain((A, B), [0.9, 0.8])
        >>> np.sort(np.linalg.eigvals(A + B @ K).real).round(12).tolist()
        [0.8, 0.9]
    """
    import control  # python-control imports matplotlib: load it only when used

    a, b = _pair(model_or_AB)
    n, m = b.shape
    p = _check_poles(poles, n, allow_unstable)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if m > 1:
                k_pc = _place_multi(a, b, p)
            else:
                k_pc = control.acker(a, b, p) if _has_repeats(p) else control.place(a, b, p)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ControlError(f"pole placement failed (is (A, B) controllable?): {exc}") from None
    _refuse_unconverged(caught)
    k = -np.real(np.atleast_2d(np.asarray(k_pc, dtype=np.complex128))).astype(np.float64)
    if k.shape != (m, n) or not np.isfinite(k).all():
        raise ControlError("pole placement failed (is (A, B) controllable?): non-finite gain")
    achieved = np.real(np.poly(a + b @ k))
    wanted = np.real(np.poly(p))
    miss = np.abs(achieved - wanted).max() / (1.0 + np.abs(wanted).max())
    if miss > _POLY_TOL:
        raise ControlError(
            f"pole placement missed the poles by {miss:.3g} (characteristic polynomial); "
            "(A, B) is not controllable enough for them"
        )
    return k


def poles_from_continuous(poles_s: Sequence[complex] | np.ndarray, dt: float) -> np.ndarray:
    """Discrete poles ``exp(s dt)`` for continuous-time poles ``s`` (1/s) at period ``dt`` (s).

    A continuous pole ``-5`` (a 0.2 s time constant) at ``dt = 1e-3`` s becomes
    ``exp(-0.005) ~ 0.995``. Returns a float64 array where all poles are real, else complex.

    Example:
        >>> poles_from_continuous([-5.0, -10.0], 0.1).round(4).tolist()
        [0.6065, 0.3679]
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ControlError(f"dt must be a positive sampling period in seconds, got {dt!r}")
    s = np.atleast_1d(np.asarray(poles_s)).astype(np.complex128)
    if s.ndim != 1 or not np.isfinite(s).all():
        raise ControlError(f"poles_s must be a 1-D sequence of finite poles, got {poles_s!r}")
    z = np.exp(s * dt)
    return z.real.copy() if (s.imag == 0).all() else z


def discrete_poles(
    poles: Sequence[complex] | np.ndarray | None,
    poles_per_second: Sequence[complex] | np.ndarray | None,
    dt: float,
) -> Sequence[complex] | np.ndarray | None:
    """The one representation every design sees: discrete poles. ``poles`` are discrete
    already and pass through; ``poles_per_second`` (continuous, 1/s) become ``exp(s dt)``
    (:func:`poles_from_continuous`). The controllers call this at their edge, so a caller
    names whichever it has and nothing below converts again.

    Example:
        >>> discrete_poles(None, [-5.0], 0.1).round(4).tolist()
        [0.6065]
    """
    if poles_per_second is None:
        return poles
    if poles is not None:
        raise ControlError("give poles (discrete) or poles_per_second (1/s), not both")
    return poles_from_continuous(poles_per_second, dt)


def controllability_rank(model_or_AB: Any, rtol: float = 1e-9) -> int:  # noqa: N803
    """Numerical rank of ``control.ctrb(A, B)`` (singular values above ``rtol`` times the
    largest): ``n`` for a controllable pair."""
    import control

    a, b = _pair(model_or_AB)
    sv = np.linalg.svd(control.ctrb(a, b), compute_uv=False)
    return int((sv > rtol * sv[0]).sum()) if sv[0] > 0 else 0


def augment_integral(
    model_or_AB: Any,  # noqa: N803
    c: Sequence[float] | np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The servo augmentation of ``(A, B)`` with one integrator per output ``y = c z``.

    The integrator is ``q[k+1] = q[k] + dt * y[k]`` (forward Euler of ``q' = y``, so ``q``
    is in output-seconds whatever ``dt``), and the augmented state ``(z, q)`` obeys

        ``[z; q][k+1] = [[A, 0], [dt c, 1]] [z; q][k] + [B; 0] v[k]``.

    A gain ``K_a = [K, k_i]`` ``(1, n + 1)`` for it (from :func:`place_gain` or
    :func:`lqr_gain`) gives ``v = K z + k_i q``; with the loop stable, ``q`` settles only
    where ``y = 0``: no steady-state offset on the output, whatever constant disturbance
    or model error (the internal-model principle). The pair is controllable iff ``(A, B)``
    is and the plant has no zero at ``z = 1``, i.e. ``c (I - A)^{-1} B != 0`` (a steady
    input moves the output).

    With ``m`` inputs and ``p`` outputs (``c`` of shape ``(p, n)``) there is one integrator
    per output, ``q (p,)``; the augmented pair is ``A_a (n+p, n+p)``, ``B_a (n+p, m)`` and a
    gain ``[K, K_i]`` is ``(m, n + p)``. It is controllable iff ``(A, B)`` is and the
    steady-state gain ``C (I - A)^{-1} B`` ``(p, m)`` has rank ``p`` (each output can be
    moved on its own).

    Args:
        model_or_AB: a model, a discrete ``control.StateSpace`` or a pair ``(A, B)``.
        c: output row ``(n,)`` (or ``(1, n)``), or rows ``(p, n)``, one per output.
        dt: sampling period, seconds.

    Returns:
        ``(A_a (n+p, n+p), B_a (n+p, m))``, float64 (``(n+1, n+1)``, ``(n+1, 1)`` for one
        output and one input).

    Example:
        >>> from flinn.models import brunovsky_zoh
        >>> A_a, B_a = augment_integral(brunovsky_zoh(2, 0.1), [1.0, 0.0], 0.1)
        >>> A_a.round(3).tolist()
        [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.1, 0.0, 1.0]]
    """
    a, b = _pair(model_or_AB)
    n = a.shape[0]
    given = _as_numpy(c)
    rows = given.reshape(1, -1) if given.ndim <= 1 else given
    if rows.ndim != 2 or rows.shape[1] != n or rows.shape[0] < 1 or not np.isfinite(rows).all():
        raise ControlError(
            f"c must be a finite output row of {n} values (or rows (p, {n})), "
            f"got shape {given.shape}"
        )
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ControlError(f"dt must be a positive sampling period in seconds, got {dt!r}")
    p = rows.shape[0]
    a_aug = np.zeros((n + p, n + p))
    a_aug[:n, :n] = a
    a_aug[n:, :n] = dt * rows
    a_aug[n:, n:] = np.eye(p)
    b_aug = np.vstack([b, np.zeros((p, b.shape[1]))])
    return a_aug, b_aug


def lqr_gain(
    model_or_AB: Any,  # noqa: N803
    q: np.ndarray | Sequence[Sequence[float]],
    r: float | np.ndarray,
) -> np.ndarray:
    """Discrete LQR gain ``K`` ``(m, n)`` for ``(A, B)``, in flinn's sign (``v = K z``).

    Minimises ``sum_k z[k]' Q z[k] + v[k]' R v[k]`` with ``control.dlqr`` (python-control
    returns ``K_pc`` for ``v = -K_pc z``; this is ``-K_pc``).

    Args:
        model_or_AB: a model, a discrete ``control.StateSpace`` or a pair ``(A, B)``.
        q: symmetric positive semi-definite ``(n, n)`` state weight.
        r: positive input weight: a number or ``(1, 1)`` for one input; for ``m`` inputs a
            number (``r I``), ``m`` diagonal entries or a symmetric positive definite
            ``(m, m)``.

    Raises:
        ControlError: malformed or indefinite weights, or a pair the Riccati equation has no
            stabilising solution for (not stabilisable / detectable).
    """
    import control

    a, b = _pair(model_or_AB)
    n, m = b.shape
    q_m = _as_numpy(q)
    if m > 1:
        r_m = _input_weight(r, m)
    else:
        r_m = _as_numpy(r).reshape(1, 1) if np.size(r) == 1 else _as_numpy(r)
    if q_m.shape != (n, n) or not np.isfinite(q_m).all():
        raise ControlError(f"Q must be a finite ({n}, {n}) matrix, got shape {q_m.shape}")
    if not np.allclose(q_m, q_m.T, rtol=1e-12, atol=1e-12 * (1 + np.abs(q_m).max())):
        raise ControlError("Q must be symmetric")
    if np.linalg.eigvalsh(q_m).min() < -1e-12 * (1 + np.abs(q_m).max()):
        raise ControlError("Q must be positive semi-definite")
    if m == 1 and (r_m.shape != (1, 1) or not (np.isfinite(r_m).all() and r_m[0, 0] > 0)):
        raise ControlError(
            f"R must be one positive number (one input), got {np.ravel(r_m).tolist()}"
        )
    try:
        k_pc, _, _ = control.dlqr(a, b, q_m, r_m)
    except (ValueError, np.linalg.LinAlgError, control.ControlArgument) as exc:
        raise ControlError(f"dlqr failed (is (A, B) stabilisable?): {exc}") from None
    k = -np.asarray(k_pc, dtype=np.float64).reshape(m, n)
    if not np.isfinite(k).all():
        raise ControlError("dlqr failed (is (A, B) stabilisable?): non-finite gain")
    return k


def _input_weight(r: Any, m: int) -> np.ndarray:
    """``R`` ``(m, m)`` from a number, ``m`` diagonal entries or a matrix; symmetric
    positive definite, else :class:`ControlError`."""
    r_a = _as_numpy(r)
    if r_a.size == 1:
        r_a = float(r_a.reshape(-1)[0]) * np.eye(m)
    elif r_a.shape == (m,):
        r_a = np.diag(r_a)
    if r_a.shape != (m, m) or not np.isfinite(r_a).all():
        raise ControlError(
            f"R must be a number, {m} diagonal entries or a ({m}, {m}) matrix, got shape "
            f"{_as_numpy(r).shape}"
        )
    if not np.allclose(r_a, r_a.T, rtol=1e-12, atol=1e-12 * (1 + np.abs(r_a).max())):
        raise ControlError("R must be symmetric")
    if not np.linalg.eigvalsh(0.5 * (r_a + r_a.T)).min() > 0:
        raise ControlError("R must be positive definite")
    return r_a
