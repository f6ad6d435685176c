"""Closed-loop benchmark: the learned controller against analytic feedback linearizations.

On the *true* system, from the same seeded initial states, with the same design (poles or LQR
weights), the same zero-order hold and the same input saturation, it runs

* ``learned``: :class:`~flinn.feedback.LinearizingController` through the learned model
  (integral action and feed-forward, as designed by default);
* ``analytic_exact``: the textbook feedback linearization of the true model;
* ``analytic_wrong``: the same of the paper's slightly wrong model (``system.uncertain()``),

in three scenarios: regulation to the origin, regulation to a non-zero equilibrium, and
tracking of a smooth reference for the output ``h = x1``. Distances are measured per state in
units of the training box width (``system.initial_box``): "settled" means inside a ball of
``radius`` (default 1 %) of the box width around the target and staying there.

A system with ``m >= 2`` inputs (:class:`~flinn.systems.multi_input.MultiInputSystem`) runs
the same scenarios with :class:`~flinn.feedback.MultiLinearizingController` and
:class:`~flinn.feedback.MultiAnalyticController`, integrating and linearizing on the
system's ``output_states`` (one per input), saturating each input to its own training
range. Its non-zero equilibrium fixes every output (:data:`EQUILIBRIUM_OUTPUTS`), the
tracked output is the first one, ``x[output_states[0]]``, while the others hold their
equilibrium values, and ``peak_u`` is the largest ``|u_j|`` over the inputs (the per-input
peaks are in ``peak_u_per_input``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..analytic import AnalyticLinearization
from ..errors import ControlError, FlinnError
from ..feedback import (
    AnalyticController,
    BlockLinearization,
    LinearizingController,
    MultiAnalyticController,
    MultiLinearizingController,
    TrustRegion,
)
from ..systems.base import ControlAffineSystem
from ..systems.registry import is_multi_input
from .closed_loop import ClosedLoopResult, simulate_closed_loop

__all__ = [
    "BenchmarkConfig",
    "ControlBenchmark",
    "LoopMetrics",
    "ScenarioResult",
    "SineReference",
    "default_poles",
    "equilibrium_at",
    "equilibrium_at_outputs",
    "loop_metrics",
    "plot_benchmark",
    "reference_states",
    "reference_states_multi",
    "run_control_benchmark",
]

#: Output value of each built-in system's non-zero equilibrium (x1, state units): inside half
#: the training box, with an equilibrium input well inside the training input range.
EQUILIBRIUM_OUTPUT = {"c1": 2.0, "c2": 0.5, "c3": 0.2}
#: Continuous poles (1/s) per system. C1: the issue's -3, -4 /s. C2, C3: a few times slower
#: than the data's fastest content (the multi-sine excitation) and within what +-4.5 of input
#: can deliver from half the box (see docs/closed_loop_notes.md).
DEFAULT_POLES = {
    "c1": (-3.0, -4.0),
    "c2": (-2.0, -2.5, -3.0),
    "c3": (-4.0, -5.0, -6.0, -7.0),
    # Two-link arm, -2 and -2.5 /s per joint (each pole twice: control.place gives the
    # decoupled gain, the same response per joint). From half the box (0.5 pi rad off) a
    # faster pair asks for several times the training torques (+-18, +-8 N m) at the start.
    "two-link-arm": (-2.0, -2.5, -2.0, -2.5),
    # Mixed chains: C1's -3, -4 /s on the (x1, x2) chain and -3 /s on x3 (its input gain
    # b0 + b1 cos x1 >= 1 with +-4 of training input reaches it easily).
    "mixed-chains": (-3.0, -4.0, -3.0),
}
#: Output values (one per input, at ``output_states``) of each built-in multi-input system's
#: non-zero equilibrium. Arm: link 1 at -1.2 rad (0.37 rad above hanging), elbow at 0.5 rad;
#: its gravity torques (9.1, 3.8) N m are about half the training torque range (the origin,
#: the arm held horizontal, needs (19.6, 4.9) N m, at the edge of that range). Mixed chains:
#: x1 = 2 as C1's, x3 = 0.5, with inputs (0.47, 0.09).
EQUILIBRIUM_OUTPUTS = {"two-link-arm": (-1.2, 0.5), "mixed-chains": (2.0, 0.5)}


def default_poles(system: ControlAffineSystem) -> list[float]:
    """Continuous poles (1/s) for ``system``: :data:`DEFAULT_POLES` for a built-in one, else
    ``-2, -2.5, -3, ...`` (``n`` of them)."""
    chosen = DEFAULT_POLES.get(getattr(system, "name", ""))
    return list(chosen) if chosen is not None else [-2.0 - 0.5 * i for i in range(system.n)]


def equilibrium_at(
    system: ControlAffineSystem, value: float, output: int = 0, guess: Sequence[float] | None = None
) -> tuple[np.ndarray, float]:
    """An equilibrium ``(x_eq (n,), u_eq)`` of ``system`` with ``x_eq[output] = value``.

    Solves ``f(x) + g(x) u = 0``, ``x[output] = value`` (``n + 1`` equations, ``n + 1``
    unknowns) by damped Gauss-Newton with autograd Jacobians, from ``guess`` (default:
    ``value`` in the output, 0 elsewhere). Raises :class:`FlinnError` if it does not converge.
    """
    n = system.n

    def equations(p: torch.Tensor) -> torch.Tensor:
        r = system.dynamics(p[:n][None], p[n:])[0]
        return torch.cat([r, (p[output] - value)[None]])

    def residual(p: np.ndarray) -> np.ndarray:
        return equations(torch.as_tensor(p)).detach().numpy()

    def jacobian(p: np.ndarray) -> np.ndarray:
        # Autograd, not finite differences: these step across a kink such as C3's sgn(x4).
        return torch.autograd.functional.jacobian(equations, torch.as_tensor(p)).numpy()

    p = np.zeros(n + 1)
    if guess is not None:
        p[:n] = np.asarray(guess, dtype=np.float64)
    p[output] = value
    res = residual(p)
    for _ in range(100):
        if np.abs(res).max() <= 1e-12 * (1 + abs(value)):
            break
        step = np.linalg.lstsq(jacobian(p), -res, rcond=None)[0]
        t = 1.0
        while t > 1e-6:  # halve the step until the residual decreases
            cand = p + t * step
            # A component zero to rounding is set to zero: at a kink (C3's sgn(x4)) the
            # equilibrium sits exactly on it, and 1e-17 would switch the friction on.
            cand[np.abs(cand) < 1e-13] = 0.0
            r_new = residual(cand)
            if np.linalg.norm(r_new) < np.linalg.norm(res):
                p, res = cand, r_new
                break
            t *= 0.5
        else:
            break
    if not np.abs(res).max() <= 1e-9 * (1 + abs(value)):
        raise FlinnError(
            f"no equilibrium of {system!r} with x[{output}] = {value} found "
            f"(residual {np.abs(res).max():.3g})"
        )
    return p[:n].copy(), float(p[n])


def equilibrium_at_outputs(
    system: Any, values: Sequence[float], guess: Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """An equilibrium ``(x_eq (n,), u_eq (m,))`` of a system with ``m >= 2`` inputs whose
    outputs ``x[system.output_states]`` are ``values`` (one per input).

    Solves ``f(x) + G(x) u = 0`` with the ``m`` outputs fixed (``n + m`` equations and
    unknowns) by the damped Gauss-Newton of :func:`equilibrium_at`, from ``guess`` (default:
    the outputs at ``values``, 0 elsewhere). Raises :class:`FlinnError` if it does not
    converge.
    """
    n, m = system.n, system.m
    outs = list(system.output_states)
    target = np.asarray(values, dtype=np.float64).reshape(-1)
    if target.shape != (m,) or len(outs) != m:
        raise FlinnError(f"values: give {m} output values (one per input), got {list(values)}")
    scale = 1.0 + float(np.abs(target).max())

    def equations(p: torch.Tensor) -> torch.Tensor:
        r = system.dynamics(p[:n][None], p[n:][None])[0]
        return torch.cat([r, p[outs] - torch.as_tensor(target)])

    def residual(p: np.ndarray) -> np.ndarray:
        return equations(torch.as_tensor(p)).detach().numpy()

    p = np.zeros(n + m)
    if guess is not None:
        p[:n] = np.asarray(guess, dtype=np.float64)
    p[outs] = target
    res = residual(p)
    for _ in range(100):
        if np.abs(res).max() <= 1e-12 * scale:
            break
        jac = torch.autograd.functional.jacobian(equations, torch.as_tensor(p)).numpy()
        step = np.linalg.lstsq(jac, -res, rcond=None)[0]
        t = 1.0
        while t > 1e-6:
            r_new = residual(p + t * step)
            if np.linalg.norm(r_new) < np.linalg.norm(res):
                p, res = p + t * step, r_new
                break
            t *= 0.5
        else:
            break
    if not np.abs(res).max() <= 1e-9 * scale:
        raise FlinnError(
            f"no equilibrium of {system!r} with outputs {target.tolist()} found "
            f"(residual {np.abs(res).max():.3g})"
        )
    return p[:n].copy(), p[n:].copy()


@dataclass(frozen=True)
class SineReference:
    """``r(t) = offset + amplitude sin(omega t)`` for the output, with its derivatives."""

    offset: float
    amplitude: float
    omega: float

    def derivatives(self, t: np.ndarray, order: int) -> np.ndarray:
        """``[r, r', ..., r^(order)]`` at times ``t`` ``(T,)``, shape ``(T, order + 1)``."""
        cols = []
        for k in range(order + 1):
            phase = np.sin(self.omega * t + k * math.pi / 2)
            cols.append(self.amplitude * self.omega**k * phase + (self.offset if k == 0 else 0))
        return np.stack(cols, axis=1)


def reference_states(
    system: ControlAffineSystem, ref: SineReference, times: np.ndarray
) -> np.ndarray:
    """The state trajectory ``(T, n)`` of ``system`` whose output ``x1`` is ``r(t)``.

    By flatness: ``x_ref = phi^{-1}(r, r', ..., r^(n-1))`` through the analytic linearization
    of the true model (``h = x1`` has relative degree ``n`` for C1-C3). Every controller in
    the benchmark gets the same reference states; each maps them through its own
    linearization (``z_ref = phi(x_ref)``) and its own feed-forward.
    """
    lin = AnalyticLinearization(system)
    z = torch.as_tensor(ref.derivatives(times, system.n - 1))
    guess = torch.zeros_like(z)
    guess[:, 0] = z[:, 0]
    x = lin.phi_inverse(z, guess)
    return x.numpy()


def reference_states_multi(
    system: Any, ref: SineReference, times: np.ndarray, x_eq: np.ndarray
) -> np.ndarray:
    """The state trajectory ``(T, n)`` of an ``m``-input system whose first output follows
    ``r(t)`` while the other outputs hold their values at ``x_eq``.

    By flatness, through the true model's block linearization
    (:class:`~flinn.feedback.BlockLinearization`): ``z`` is ``(r, r', ..., r^(r_1 - 1))`` on
    the first chain and ``(y_i, 0, ..., 0)`` on the others, and ``x_ref = phi^{-1}(z)``.
    """
    lin = BlockLinearization(system)
    eq = np.asarray(x_eq, dtype=np.float64).reshape(-1)
    cols = []
    for i, (out, r) in enumerate(zip(lin.outputs, lin.relative_degree, strict=True)):
        if i == 0:
            cols.append(ref.derivatives(times, r - 1))
        else:
            chain = np.zeros((len(times), r))
            chain[:, 0] = eq[out]
            cols.append(chain)
    z = torch.as_tensor(np.concatenate(cols, axis=1))
    guess = torch.as_tensor(np.broadcast_to(eq, z.shape).copy())
    return lin.phi_inverse(z, guess).numpy()


@dataclass(frozen=True)
class LoopMetrics:
    """Closed-loop figures of one controller in one scenario, per initial state ``(N,)``.

    Distances are per state in box widths (``|x_i - x_ref,i| / width_i``), max over states.

    Attributes:
        settling_time: first time after which the loop stays in the ball, s (inf: never).
        offset: steady-state offset, the mean distance over the last 10 % of the run.
        ise: integral of the squared (box-width) distance over the run, s (the whole
            state: on C3 the motor speed's excursions dominate it).
        ise_output: the same for the output error ``(x1 - r1) / width1`` alone (the
            ``output`` state of :func:`loop_metrics`), the classic servo ISE.
        peak_u: largest |u| applied (with ``m >= 2`` inputs: over all inputs, in each
            input's units).
        rms_tracking: RMS of ``x1 - r`` (state units) over the run (tracking only).
        rms_tracking_late: the same over the second half (after the transient).
        diverged: the loop blew up.
        out_of_domain: fraction of samples the controller flagged outside its trust region.
        saturated: fraction of samples with the input (any input) clipped.
        peak_u_per_input: ``(N, m)``, the largest ``|u_j|`` per input; None for one input.
    """

    settling_time: np.ndarray
    offset: np.ndarray
    ise: np.ndarray
    ise_output: np.ndarray
    peak_u: np.ndarray
    diverged: np.ndarray
    out_of_domain: np.ndarray
    saturated: np.ndarray
    rms_tracking: np.ndarray | None = None
    rms_tracking_late: np.ndarray | None = None
    peak_u_per_input: np.ndarray | None = None

    @property
    def settled_fraction(self) -> float:
        """Fraction of the loops that settled within the run."""
        return float(np.isfinite(self.settling_time).mean())

    def summary(self) -> dict[str, Any]:
        """Medians and extremes, JSON-ready (``None`` for infinity)."""

        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        out: dict[str, Any] = {
            "settled_fraction": self.settled_fraction,
            "settling_time_median_s": num(float(np.median(self.settling_time))),
            "settling_time_max_s": num(float(np.max(self.settling_time))),
            "offset_median": num(float(np.nanmedian(self.offset))),
            "offset_max": num(float(np.nanmax(self.offset))),
            "ise_median": num(float(np.nanmedian(self.ise))),
            "ise_output_median": num(float(np.nanmedian(self.ise_output))),
            "peak_u_max": num(float(np.nanmax(self.peak_u))),
            "diverged": int(self.diverged.sum()),
            "out_of_domain_fraction": float(np.mean(self.out_of_domain)),
            "saturated_fraction": float(np.mean(self.saturated)),
        }
        if self.rms_tracking is not None and self.rms_tracking_late is not None:
            out["rms_tracking_median"] = num(float(np.nanmedian(self.rms_tracking)))
            out["rms_tracking_late_median"] = num(float(np.nanmedian(self.rms_tracking_late)))
        if self.peak_u_per_input is not None:
            out["peak_u_max_per_input"] = [
                num(float(v)) for v in np.nanmax(self.peak_u_per_input, axis=0)
            ]
        return out


def loop_metrics(
    result: ClosedLoopResult,
    x_ref: np.ndarray,
    width: np.ndarray,
    radius: float,
    tracking: bool = False,
    output: int = 0,
) -> LoopMetrics:
    """:class:`LoopMetrics` of ``result`` against ``x_ref`` (``(n,)`` or ``(K+1, n)``);
    ``output``: the state index of the output (``ise_output``, tracking errors)."""
    x = result.x
    ref = np.broadcast_to(np.asarray(x_ref, dtype=np.float64), x.shape[1:])
    dist = (np.abs(x - ref[None]) / width).max(axis=2)  # (N, K+1), NaN after a blow-up
    outside = ~(dist <= radius)
    samples = outside.shape[1]
    last_out = samples - 1 - np.argmax(outside[:, ::-1], axis=1)
    last_out = np.where(outside.any(axis=1), last_out, -1)
    settled = last_out < samples - 1
    times = result.times
    settling = np.where(settled, times[np.minimum(last_out + 1, samples - 1)], np.inf)
    tail = max(1, samples // 10)
    with np.errstate(invalid="ignore"):
        offset = np.nanmean(dist[:, -tail:], axis=1) if np.isfinite(dist).any() else dist[:, -1]
    diverged = result.diverged
    offset = np.where(diverged, np.inf, offset)
    ise = np.where(diverged, np.inf, np.nansum(dist[:, :-1] ** 2, axis=1) * result.dt)
    j = output
    out_err = (x[:, :-1, j] - ref[None, :-1, j]) / width[j]
    ise_output = np.where(diverged, np.inf, np.nansum(out_err**2, axis=1) * result.dt)
    per_input = None
    if result.u.ndim == 3:  # m >= 2 inputs
        per_input = np.nanmax(np.abs(result.u[:, :-1]), axis=1)
        peak_u = per_input.max(axis=1)
    else:
        peak_u = np.nanmax(np.abs(result.u[:, :-1]), axis=1)
    od = result.out_of_domain if result.out_of_domain is not None else np.zeros(x.shape[:2], bool)
    sat = result.saturated if result.saturated is not None else np.zeros(x.shape[:2], bool)
    if sat.ndim == 3:
        sat = sat.any(axis=2)
    rms = late = None
    if tracking:
        e = x[:, :, j] - ref[None, :, j]
        rms = np.sqrt(np.mean(e**2, axis=1))
        late = np.sqrt(np.mean(e[:, samples // 2 :] ** 2, axis=1))
        rms = np.where(diverged, np.inf, rms)
        late = np.where(diverged, np.inf, late)
    return LoopMetrics(
        settling_time=settling,
        offset=offset,
        ise=ise,
        ise_output=ise_output,
        peak_u=peak_u,
        diverged=diverged,
        out_of_domain=od.mean(axis=1),
        saturated=sat.mean(axis=1),
        rms_tracking=rms,
        rms_tracking_late=late,
        peak_u_per_input=per_input,
    )


class _Tracking:
    """A servo controller fed the reference state of each sample (and of the next)."""

    def __init__(self, ctrl: Any, x_ref: np.ndarray) -> None:
        self.ctrl, self.x_ref, self.k = ctrl, x_ref, 0
        self.dt = ctrl.dt

    @property
    def last_flags(self) -> Any:
        return self.ctrl.last_flags

    def reset(self, batch: int) -> None:
        self.ctrl.reset(batch)
        self.k = 0

    def __call__(self, x: Any) -> Any:
        k = min(self.k, len(self.x_ref) - 1)
        nxt = min(k + 1, len(self.x_ref) - 1)
        self.k += 1
        return self.ctrl(x, x_ref=self.x_ref[k], x_ref_next=self.x_ref[nxt])


@dataclass(frozen=True)
class BenchmarkConfig:
    """What the benchmark runs.

    Attributes:
        poles: continuous poles (1/s), ``n`` of them (the learned controller adds its
            integrator pole, see :class:`~flinn.feedback.LinearizingController`); default
            :data:`DEFAULT_POLES` for a built-in system. Exclusive with ``lqr``.
        lqr: ``(Q, R)`` on ``x - x_eq`` and ``u - u_eq`` for every controller.
        x_eq: the non-zero equilibrium to regulate to; default the equilibrium at
            :data:`EQUILIBRIUM_OUTPUT` (or 10 % of the box width in ``x1``).
        duration: seconds per run; starts: initial states; seed: their seed.
        radius: settling ball, fraction of the box width per state.
        u_limit: saturation for every controller (default: the learned model's training
            input range); see :func:`~flinn.feedback.input_bounds`.
        tracking: run the tracking scenario (a sine of 5 % of the box width at 1 rad/s
            around the non-zero equilibrium's output).
        substeps: RK4 steps per hold period for the true system.
        learned_options: extra options for the learned controller.
        dt: the hold period when no learned model is given (``model=None``: the analytic
            controllers alone); default the system's paper sampling period.
    """

    poles: Sequence[complex] | None = None
    lqr: tuple[Any, Any] | None = None
    x_eq: Sequence[float] | None = None
    duration: float = 5.0
    starts: int = 20
    seed: int = 0
    radius: float = 0.01
    u_limit: float | Sequence[float] | None = None
    tracking: bool = True
    substeps: int = 4
    learned_options: dict[str, Any] = field(default_factory=dict)
    dt: float | None = None


@dataclass(frozen=True)
class ScenarioResult:
    """One scenario: every controller's closed loop and metrics from the same starts."""

    name: str
    x_target: np.ndarray
    runs: dict[str, ClosedLoopResult]
    metrics: dict[str, LoopMetrics]
    reference: np.ndarray | None = None


@dataclass(frozen=True)
class ControlBenchmark:
    """The benchmark's results (see :func:`run_control_benchmark`); ``u_bounds`` is
    ``(lo, hi)``, floats for one input, ``(m,)`` arrays for ``m >= 2``."""

    system: str
    dt: float
    poles_continuous: list[complex] | None
    lqr: tuple[Any, Any] | None
    u_bounds: tuple[Any, Any]
    width: np.ndarray
    radius: float
    x0: np.ndarray
    scenarios: list[ScenarioResult]
    designs: dict[str, dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (medians, extremes, ratios to the exact analytic controller)."""
        out: dict[str, Any] = {
            "system": self.system,
            "dt": self.dt,
            "poles_continuous": None
            if self.poles_continuous is None
            else [[complex(p).real, complex(p).imag] for p in self.poles_continuous],
            "lqr": None
            if self.lqr is None
            else [np.asarray(self.lqr[0]).tolist(), np.asarray(self.lqr[1]).tolist()],
            "u_bounds": _bounds_json(self.u_bounds),
            "box_width": self.width.tolist(),
            "radius_box_fraction": self.radius,
            "initial_states": self.x0.tolist(),
            "designs": self.designs,
            "scenarios": {},
        }
        for sc in self.scenarios:
            entry: dict[str, Any] = {"x_target": sc.x_target.tolist()}
            for name, m in sc.metrics.items():
                entry[name] = m.summary()
            exact = sc.metrics.get("analytic_exact")
            learned = sc.metrics.get("learned")
            if exact is not None and learned is not None:
                entry["learned_vs_exact"] = _ratios(learned, exact)
            out["scenarios"][sc.name] = entry
        return out


def _bounds_json(bounds: tuple[Any, Any]) -> list[Any]:
    """``[lo, hi]`` with None for an infinite bound; per input (lists) for ``m >= 2``."""
    if np.ndim(bounds[0]) == 0:
        return [v if math.isfinite(v) else None for v in bounds]
    return [[float(v) if math.isfinite(v) else None for v in side] for side in bounds]


def _ratios(learned: LoopMetrics, exact: LoopMetrics) -> dict[str, float | None]:
    def ratio(a: float, b: float) -> float | None:
        if not (math.isfinite(a) and math.isfinite(b)) or b <= 0:
            return None
        return a / b

    out = {
        "settling_time_median": ratio(
            float(np.median(learned.settling_time)), float(np.median(exact.settling_time))
        ),
        "settling_time_max": ratio(
            float(np.max(learned.settling_time)), float(np.max(exact.settling_time))
        ),
    }
    if learned.rms_tracking is not None and exact.rms_tracking is not None:
        out["rms_tracking_median"] = ratio(
            float(np.median(learned.rms_tracking)), float(np.median(exact.rms_tracking))
        )
    return out


def _initial_states(system: ControlAffineSystem, count: int, seed: int) -> np.ndarray:
    low, high = (np.asarray(b, dtype=np.float64) for b in system.initial_box)
    mid, half = (low + high) / 2, (high - low) / 2
    rng = np.random.default_rng(seed)
    return mid + rng.uniform(-0.5, 0.5, size=(count, system.n)) * half


def run_control_benchmark(
    model: Any,
    system: Any,
    config: BenchmarkConfig | None = None,
    wrong_model: Any = None,
    progress: Callable[[str], None] | None = None,
) -> ControlBenchmark:
    """Run the learned and the analytic controllers side by side on the true ``system``.

    Args:
        model: the learned :class:`~flinn.models.FLNet` (its ``dt`` is the hold period), or
            None to run the analytic controllers alone (at ``config.dt``; ``u_limit=None``
            then means no saturation).
        system: the true system (``initial_box`` gives the starts and the box width): a
            single-input one or a :class:`~flinn.systems.multi_input.MultiInputSystem` with
            ``m >= 2`` inputs (see the module docstring).
        config: what to run (:class:`BenchmarkConfig`).
        wrong_model: the analytic baseline's model, default ``system.uncertain()`` when it
            exists (skipped otherwise).
        progress: called with a line of text before each closed-loop run.
    """
    cfg = config or BenchmarkConfig()
    multi = is_multi_input(system)
    dt = _hold_period(model, system, cfg)
    n = system.n
    name = getattr(system, "name", "") or type(system).__name__
    if cfg.poles is not None and cfg.lqr is not None:
        raise ControlError("give poles or lqr, not both")
    poles_s = None
    if cfg.lqr is None:
        poles_s = list(cfg.poles) if cfg.poles is not None else default_poles(system)
        if len(poles_s) != n:
            raise ControlError(f"poles: give {n} continuous poles, got {len(poles_s)}")
    if wrong_model is None and hasattr(system, "uncertain"):
        wrong_model = system.uncertain()
    low, high = (np.asarray(b, dtype=np.float64) for b in system.initial_box)
    width = high - low
    x0 = _initial_states(system, cfg.starts, cfg.seed)
    if model is not None:
        region = TrustRegion.of_model(model)
    else:
        region = TrustRegion.unbounded_multi(n, system.m) if multi else TrustRegion.unbounded(n)
    from ..feedback.trust_region import input_bounds, input_bounds_multi

    if multi:
        u_bounds: tuple[Any, Any] = input_bounds_multi(cfg.u_limit, region, system.m)
    else:
        u_bounds = input_bounds(cfg.u_limit, region)
    output = system.output_states[0] if multi else 0
    if cfg.x_eq is not None:
        x_eq_nz = np.asarray(cfg.x_eq, dtype=np.float64).reshape(-1)
    elif multi:
        outs = list(system.output_states)
        values = EQUILIBRIUM_OUTPUTS.get(name, low[outs] + 0.6 * width[outs])
        x_eq_nz, _ = equilibrium_at_outputs(system, values)
    else:
        value = EQUILIBRIUM_OUTPUT.get(name, float(low[0] + 0.6 * width[0]))
        x_eq_nz, _ = equilibrium_at(system, value)

    def design(x_eq: np.ndarray) -> dict[str, Any]:
        if poles_s is not None:
            return {"poles": np.exp(np.asarray(poles_s, dtype=complex) * dt)}
        return {"lqr": cfg.lqr}

    def controllers(x_eq: np.ndarray) -> dict[str, Any]:
        spec = design(x_eq)
        if "poles" in spec and np.all(np.imag(spec["poles"]) == 0):
            spec["poles"] = np.real(spec["poles"])
        if multi:
            return _multi_controllers(
                model, system, wrong_model, dt, x_eq, u_bounds, region, spec, cfg
            )
        out = {}
        if model is not None:
            out["learned"] = LinearizingController(
                model, x_eq=x_eq, u_limit=u_bounds, **spec, **cfg.learned_options
            )
        out["analytic_exact"] = AnalyticController(
            system, dt, x_eq=x_eq, u_limit=u_bounds, domain=region, **spec
        )
        if wrong_model is not None:
            out["analytic_wrong"] = AnalyticController(
                wrong_model, dt, x_eq=x_eq, u_limit=u_bounds, domain=region, **spec
            )
        return out

    scenarios: list[ScenarioResult] = []
    designs: dict[str, dict[str, Any]] = {}
    plan = [("origin", np.zeros(n)), ("equilibrium", x_eq_nz)]
    for label, target in plan:
        runs, metrics = {}, {}
        for key, ctrl in controllers(target).items():
            if progress:
                progress(f"{name} {label}: {key}")
            designs[f"{label}/{key}"] = ctrl.describe()
            res = simulate_closed_loop(
                system, ctrl, x0, cfg.duration, substeps=cfg.substeps, on_blowup="mark"
            )
            runs[key] = res
            metrics[key] = loop_metrics(res, target, width, cfg.radius, output=output)
        scenarios.append(ScenarioResult(label, target, runs, metrics))
    if cfg.tracking:
        steps = round(cfg.duration / dt)
        times = np.arange(steps + 1) * dt
        ref = SineReference(float(x_eq_nz[output]), 0.05 * float(width[output]), 1.0)
        if multi:
            x_ref = reference_states_multi(system, ref, times, x_eq_nz)
        else:
            x_ref = reference_states(system, ref, times)
        runs, metrics = {}, {}
        for key, ctrl in controllers(x_eq_nz).items():
            if progress:
                progress(f"{name} tracking: {key}")
            res = simulate_closed_loop(
                system,
                _Tracking(ctrl, x_ref),
                x0,
                cfg.duration,
                substeps=cfg.substeps,
                on_blowup="mark",
            )
            runs[key] = res
            metrics[key] = loop_metrics(res, x_ref, width, cfg.radius, tracking=True, output=output)
        scenarios.append(ScenarioResult("tracking", x_eq_nz, runs, metrics, reference=x_ref))
    return ControlBenchmark(
        system=name,
        dt=dt,
        poles_continuous=poles_s,
        lqr=cfg.lqr,
        u_bounds=u_bounds,
        width=width,
        radius=cfg.radius,
        x0=x0,
        scenarios=scenarios,
        designs=designs,
    )


def _hold_period(model: Any, system: Any, cfg: BenchmarkConfig) -> float:
    """The model's period, else ``cfg.dt``, else the system's paper sampling period."""
    if model is not None:
        return float(model.dt)
    if cfg.dt is not None:
        return float(cfg.dt)
    paper = getattr(system, "paper", None)
    if paper is None:
        raise ControlError("without a learned model give BenchmarkConfig.dt (the hold period)")
    return float(paper.dt)


def _multi_controllers(
    model: Any,
    system: Any,
    wrong_model: Any,
    dt: float,
    x_eq: np.ndarray,
    u_bounds: tuple[np.ndarray, np.ndarray],
    region: TrustRegion,
    spec: dict[str, Any],
    cfg: BenchmarkConfig,
) -> dict[str, Any]:
    """The benchmark's controllers for ``m >= 2`` inputs, all on ``system.output_states``."""
    outputs = tuple(system.output_states)
    limit = np.stack(u_bounds)  # (2, m): (lo, hi) per input
    out: dict[str, Any] = {}
    if model is not None:
        options = {"outputs": outputs, **cfg.learned_options}
        out["learned"] = MultiLinearizingController(
            model, x_eq=x_eq, u_limit=limit, **spec, **options
        )
    out["analytic_exact"] = MultiAnalyticController(
        system, dt, x_eq=x_eq, u_limit=limit, domain=region, outputs=outputs, **spec
    )
    if wrong_model is not None:
        out["analytic_wrong"] = MultiAnalyticController(
            wrong_model, dt, x_eq=x_eq, u_limit=limit, domain=region, outputs=outputs, **spec
        )
    return out


_STYLE = {
    "learned": {"color": "tab:blue", "lw": 1.4, "ls": "-"},
    "analytic_exact": {"color": "0.25", "lw": 1.0, "ls": "--"},
    "analytic_wrong": {"color": "tab:red", "lw": 1.0, "ls": ":"},
}


def plot_benchmark(
    bench: ControlBenchmark,
    scenario: str,
    state_names: Sequence[str] | None = None,
    count: int = 4,
) -> Any:
    """State and input traces of one scenario: learned vs analytic, the first ``count``
    starts. Returns a ``matplotlib.figure.Figure`` (save it with ``fig.savefig``)."""
    from matplotlib.figure import Figure

    found = [s for s in bench.scenarios if s.name == scenario]
    if not found:
        names = [s.name for s in bench.scenarios]
        raise FlinnError(f"scenario must be one of {names}, got {scenario!r}")
    sc = found[0]
    first = next(iter(sc.runs.values()))
    n = first.x.shape[2]
    names = list(state_names) if state_names is not None else [f"x{i + 1}" for i in range(n)]
    shown = min(count, first.x.shape[0])
    m = first.u.shape[2] if first.u.ndim == 3 else 1  # one input axis per input
    fig = Figure(figsize=(8.0, 1.9 * (n + m)), layout="constrained")
    axes = fig.subplots(n + m, 1, sharex=True)
    for j in range(n):
        ax = axes[j]
        target = sc.reference[:, j] if sc.reference is not None else None
        half = bench.radius * bench.width[j]
        if target is None:
            ax.axhspan(sc.x_target[j] - half, sc.x_target[j] + half, color="tab:green", alpha=0.15)
        else:
            ax.plot(first.times, target, color="tab:green", lw=2.5, alpha=0.4, label="reference")
        for key, res in sc.runs.items():
            style = _STYLE.get(key, {})
            for i in range(shown):
                label = None
                if j == 0 and i == 0:
                    s = sc.metrics[key].summary()
                    t = s["settling_time_median_s"]
                    label = f"{key} (settled {s['settled_fraction']:.0%}, median " + (
                        f"{t:.2f} s)" if t is not None else "never)"
                    )
                ax.plot(res.times, res.x[i, :, j], label=label, **style)
        ax.set_ylabel(names[j])
        ax.grid(alpha=0.3)
    if m > 1:
        _plot_inputs(axes[n:], sc, bench, shown)
    else:
        ax_u = axes[n]
        for key, res in sc.runs.items():
            for i in range(shown):
                ax_u.plot(res.times[:-1], res.u[i, :-1], **_STYLE.get(key, {}))
        for bound in bench.u_bounds:
            if math.isfinite(bound):
                ax_u.axhline(bound, color="k", lw=0.6, alpha=0.5)
        ax_u.set_ylabel("u")
        ax_u.set_xlabel("time (s)")
        ax_u.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7)
    fig.suptitle(
        f"{bench.system}: {scenario}, target {np.round(sc.x_target, 3).tolist()}, "
        f"ZOH dt = {bench.dt:g} s, ball {bench.radius:.0%} of box width",
        fontsize=9,
    )
    return fig


def _plot_inputs(axes: Any, sc: ScenarioResult, bench: ControlBenchmark, shown: int) -> None:
    """One axis per input ``u_j`` with its saturation bounds (``m >= 2`` inputs)."""
    for j, ax in enumerate(axes):
        for key, res in sc.runs.items():
            for i in range(shown):
                ax.plot(res.times[:-1], res.u[i, :-1, j], **_STYLE.get(key, {}))
        for side in bench.u_bounds:
            if math.isfinite(float(side[j])):
                ax.axhline(float(side[j]), color="k", lw=0.6, alpha=0.5)
        ax.set_ylabel(f"u{j + 1}")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
