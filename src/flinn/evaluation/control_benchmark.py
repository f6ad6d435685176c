"""Closed-loop benchmark: the learned controller against analytic feedback linearizations.

On the *true* system, from the same seeded initial states, with the same design (poles or LQR
weights), the same zero-order hold and the same input saturation, it runs

* ``learned``: :class:`~flinn.feedback.LinearizingController` through the learned model
  (integral action and feed-forward, as designed by default);
* ``analytic_exact``: the textbook feedback linearization of the true model;
* ``analytic_wrong``: the same of the paper's slightly wrong model (``system.uncertain()``),
* any ``peer_models`` (e.g. ``sindyc-fl``, the SINDYc model identified from the training data,
  :mod:`flinn.evaluation.peers.sindyc_control`): the same textbook law of each peer's model,

in three scenarios: regulation to the origin, regulation to a non-zero equilibrium, and
tracking of a smooth reference for the output ``h = x1``. Distances are measured per state in
units of the training box width (``system.initial_box``): "settled" means inside a ball of
``radius`` (default 1 %) of the box width around the target and staying there.

A system with ``m >= 2`` inputs (any :class:`~flinn.systems.ControlAffineSystem`) runs the same
scenarios with the same controllers, integrating and linearizing on the system's
``output_states`` (one per input), saturating each input to its own training range. Its
non-zero equilibrium fixes every output (:data:`EQUILIBRIUM_OUTPUTS`), the tracked output is
the first one, ``x[output_states[0]]``, while the others hold their equilibrium values, and
``peak_u`` is the largest ``|u_j|`` over the inputs (the per-input peaks are in
``peak_u_per_input``).

For one input, each regulation design also records ``poles_on_plant``: the continuous poles
(1/s) of the loop the controller closes on the true system, linearized at the target
(:func:`~flinn.evaluation.plant_poles.plant_loop_poles`), to compare with the designed
``poles_continuous``; a plant that is not smooth there (C3's friction at rest) records why.

The targets (equilibria, references, default poles) are in
:mod:`flinn.evaluation.control_targets`, the figures in :mod:`flinn.evaluation.control_plots`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ControlError
from ..feedback import AnalyticController, LinearizingController, TrustRegion, input_bounds
from ..feedback.learned_maps import controlling_model
from ..memory_budget import require_fits, trajectory_bytes
from ..plants import as_plant
from ..systems.base import ControlAffineSystem
from ..systems.registry import is_multi_input
from .closed_loop import ClosedLoopResult, settling_times, simulate_closed_loop
from .control_targets import (
    EQUILIBRIUM_OUTPUT,
    EQUILIBRIUM_OUTPUTS,
    SineReference,
    default_poles,
    equilibrium_at,
    equilibrium_at_outputs,
    reference_states,
    reference_states_multi,
)
from .plant_poles import plant_loop_poles
from .plant_targets import mid_range_target, start_box, steady_state_note

__all__ = [
    "BenchmarkConfig",
    "ControlBenchmark",
    "LoopMetrics",
    "ScenarioResult",
    "benchmark_starts",
    "box_starts",
    "loop_metrics",
    "run_control_benchmark",
]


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
    samples = dist.shape[1]
    tail = max(1, samples // 10)
    with np.errstate(invalid="ignore"):
        offset = np.nanmean(dist[:, -tail:], axis=1) if np.isfinite(dist).any() else dist[:, -1]
    j = output
    out_err = (x[:, :-1, j] - ref[None, :-1, j]) / width[j]
    figures = {
        "offset": offset,
        "ise": np.nansum(dist[:, :-1] ** 2, axis=1) * result.dt,
        "ise_output": np.nansum(out_err**2, axis=1) * result.dt,
    }
    if tracking:
        e = x[:, :, j] - ref[None, :, j]
        figures["rms_tracking"] = np.sqrt(np.mean(e**2, axis=1))
        figures["rms_tracking_late"] = np.sqrt(np.mean(e[:, samples // 2 :] ** 2, axis=1))
    # A loop that blew up scores inf on every error figure.
    diverged = result.diverged
    figures = {k: np.where(diverged, np.inf, v) for k, v in figures.items()}
    per_input = None
    if result.u.ndim == 3:  # m >= 2 inputs
        per_input = np.nanmax(np.abs(result.u[:, :-1]), axis=1)
        peak_u = per_input.max(axis=1)
    else:
        peak_u = np.nanmax(np.abs(result.u[:, :-1]), axis=1)
    return LoopMetrics(
        settling_time=settling_times(dist, radius, result.times),
        peak_u=peak_u,
        diverged=diverged,
        out_of_domain=_sample_fraction(result.out_of_domain, dist.shape),
        saturated=_sample_fraction(result.saturated, dist.shape),
        peak_u_per_input=per_input,
        **figures,
    )


def _sample_fraction(flags: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    """``(N,)``: the fraction of samples flagged in ``flags`` ``(N, K+1)`` or ``(N, K+1, m)``
    (any input), 0 where there are no flags."""
    if flags is None:
        flags = np.zeros(shape, bool)
    if flags.ndim == 3:
        flags = flags.any(axis=2)
    return flags.mean(axis=1)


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
        poles: continuous poles (1/s), ``n`` of them, given to every controller as
            ``poles_per_second`` (the learned controller adds its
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
    ``(lo, hi)``, floats for one input, ``(m,)`` arrays for ``m >= 2``. ``settings``: what
    the analytic controllers' loops depend on (:func:`_analytic_settings`; empty where they
    may not be reused); ``region``: the trust region their flags are against."""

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
    notes: list[str] = field(default_factory=list)
    peers: tuple[str, ...] = ()
    settings: tuple[Any, ...] = field(default=(), compare=False, repr=False)
    region: TrustRegion | None = field(default=None, compare=False, repr=False)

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
        if self.notes:
            out["notes"] = list(self.notes)
        for sc in self.scenarios:
            entry: dict[str, Any] = {"x_target": sc.x_target.tolist()}
            for name, m in sc.metrics.items():
                entry[name] = m.summary()
            exact = sc.metrics.get("analytic_exact")
            learned = sc.metrics.get("learned")
            if exact is not None and learned is not None:
                entry["learned_vs_exact"] = _ratios(learned, exact)
            for key in self.peers:
                if exact is not None and key in sc.metrics:
                    entry[f"{key}_vs_exact"] = _ratios(sc.metrics[key], exact)
            out["scenarios"][sc.name] = entry
        return out


def _bounds_json(bounds: tuple[Any, Any]) -> list[Any]:
    """``[lo, hi]`` with None for an infinite bound; per input (lists) for ``m >= 2``."""
    if np.ndim(bounds[0]) == 0:
        return [v if math.isfinite(v) else None for v in bounds]
    return [[float(v) if math.isfinite(v) else None for v in side] for side in bounds]


def _ratios(learned: LoopMetrics, exact: LoopMetrics) -> dict[str, float | None]:
    def ratio(field: str, stat: Callable[[np.ndarray], Any] = np.median) -> float | None:
        a, b = (float(stat(getattr(m, field))) for m in (learned, exact))
        if not (math.isfinite(a) and math.isfinite(b)) or b <= 0:
            return None
        return a / b

    out = {
        "settling_time_median": ratio("settling_time"),
        "settling_time_max": ratio("settling_time", np.max),
    }
    if learned.rms_tracking is not None and exact.rms_tracking is not None:
        out["rms_tracking_median"] = ratio("rms_tracking")
    return out


def benchmark_starts(system: ControlAffineSystem, count: int, seed: int) -> np.ndarray:
    """The benchmark's ``count`` seeded starts ``(count, n)`` on the middle half of
    ``system``'s initial box (the MPC comparison starts its loops there too)."""
    low, high = (np.asarray(b, dtype=np.float64) for b in system.initial_box)
    return box_starts(low, high, count, seed)


def box_starts(low: np.ndarray, high: np.ndarray, count: int, seed: int) -> np.ndarray:
    """``count`` seeded starts ``(count, n)`` uniform on the middle half of the box
    ``[low, high]``."""
    mid, half = (low + high) / 2, (high - low) / 2
    rng = np.random.default_rng(seed)
    return mid + rng.uniform(-0.5, 0.5, size=(count, len(low))) * half


@dataclass(frozen=True)
class _Setup:
    """What every benchmark fixes before its loops and reports with its results.

    ``poles_s``: the continuous poles placed (None under ``cfg.lqr``); ``width``: the box
    widths ``(n,)``; ``x0``: the starts ``(starts, n)``; ``lo``, ``hi``: the saturation
    ``(m,)``, as ``u_bounds`` (floats for one input).
    """

    cfg: BenchmarkConfig
    poles_s: list[complex] | None
    width: np.ndarray
    x0: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    u_bounds: tuple[Any, Any]

    @property
    def design(self) -> dict[str, Any]:
        """The controllers' design keywords: the poles, or the LQR weights."""
        if self.poles_s is not None:
            return {"poles_per_second": self.poles_s}
        return {"lqr": self.cfg.lqr}

    def result(
        self,
        system: str,
        dt: float,
        scenarios: list[ScenarioResult],
        designs: dict[str, dict[str, Any]],
        notes: list[str] | None = None,
        peers: Sequence[str] = (),
        settings: tuple[Any, ...] = (),
        region: TrustRegion | None = None,
    ) -> ControlBenchmark:
        """The :class:`ControlBenchmark` of these settings and the loops run on them."""
        return ControlBenchmark(
            system=system,
            dt=dt,
            poles_continuous=self.poles_s,
            lqr=self.cfg.lqr,
            u_bounds=self.u_bounds,
            width=self.width,
            radius=self.cfg.radius,
            x0=self.x0,
            scenarios=scenarios,
            designs=designs,
            notes=notes or [],
            peers=tuple(peers),
            settings=settings,
            region=region,
        )


def _design_poles(cfg: BenchmarkConfig, system: Any) -> list[complex] | None:
    """The continuous poles to place (1/s): ``cfg.poles``, else the system's defaults; None
    under ``cfg.lqr``."""
    if cfg.poles is not None and cfg.lqr is not None:
        raise ControlError("give poles or lqr, not both")
    if cfg.lqr is not None:
        return None
    poles_s = list(cfg.poles) if cfg.poles is not None else default_poles(system)
    if len(poles_s) != system.n:
        raise ControlError(f"poles: give {system.n} continuous poles, got {len(poles_s)}")
    return poles_s


def _setup(
    cfg: BenchmarkConfig,
    poles_s: list[complex] | None,
    box: tuple[np.ndarray, np.ndarray],
    region: TrustRegion,
    m: int,
) -> _Setup:
    """The starts on ``box`` (``(low, high)``, ``(n,)`` each) and the saturation in
    ``region``."""
    low, high = box
    lo, hi = input_bounds(cfg.u_limit, region, m)
    u_bounds: tuple[Any, Any] = (float(lo[0]), float(hi[0])) if m == 1 else (lo, hi)
    x0 = box_starts(low, high, cfg.starts, cfg.seed)
    return _Setup(cfg, poles_s, high - low, x0, lo, hi, u_bounds)


#: Closed loops run per start and controller: three scenarios.
_LOOPS_PER_CONTROLLER = 3


# Long: the scenarios share the setup and the closure controllers(); to split by scenario
# once the control benchmark's new rows (issue 22) have landed.
def run_control_benchmark(
    model: Any,
    system: Any,
    config: BenchmarkConfig | None = None,
    wrong_model: Any = None,
    progress: Callable[[str], None] | None = None,
    peer_models: Mapping[str, Any] | Callable[[Any], Mapping[str, Any]] | None = None,
    reuse: ControlBenchmark | None = None,
) -> ControlBenchmark:
    """Run the learned and the analytic controllers side by side on the true ``system``.

    Args:
        model: the learned :class:`~flinn.models.FLNet` (its ``dt`` is the hold period), or
            None to run the analytic controllers alone (at ``config.dt``; ``u_limit=None``
            then means no saturation).
        system: the true system (``initial_box`` gives the starts and the box width): a
            :class:`~flinn.systems.ControlAffineSystem` of one input or ``m >= 2`` inputs
            (see the module docstring); or any
            :class:`~flinn.plants.Plant` at the model's period. A plant without a known
            model (a gymnasium environment, a user's plant) has no analytic law to compare
            with: the learned controller runs alone, regulating to the origin and to
            ``config.x_eq`` when given, without the tracking scenario (see
            :func:`_black_box_benchmark`).
        config: what to run (:class:`BenchmarkConfig`).
        wrong_model: the analytic baseline's model, default ``system.uncertain()`` when it
            exists (skipped otherwise).
        progress: called with a line of text before each closed-loop run.
        peer_models: name -> a model (a :class:`~flinn.systems.ControlAffineSystem`, such as
            :class:`~flinn.evaluation.peers.sindyc_control.IdentifiedSystem`) whose textbook
            law runs beside the analytic ones, with the same design; a model whose
            linearization fails (no relative degree, a singular decoupling matrix) is left
            out with a note. Or a function of the true system that returns them, called
            once the settings are checked (so that a bad argument costs no fit). On a
            plant without a known model, a function gets the plant, and the peers' laws
            integrate the learned controller's outputs.
        reuse: an earlier benchmark (of another learned model, say) whose analytic loops
            (``analytic_exact``, ``analytic_wrong``) are taken where they would run again
            unchanged: the same system, starts, duration, hold period, saturation and design
            (its ``settings``); else they run here. Their trust-region flags are this
            benchmark's: under another trust region they are set again from the states and
            the saturation (where that is the region's input range, ``u_limit=None``; with
            another ``u_limit`` the region must be the same).
    """
    cfg = config or BenchmarkConfig()
    dt = _hold_period(model, system, cfg)
    plant = as_plant(system, dt, cfg.substeps)
    extra = 0 if peer_models is None else 1 if callable(peer_models) else len(peer_models)
    loops = cfg.starts * _LOOPS_PER_CONTROLLER * (3 + extra)
    require_fits(  # before any work, on every plant
        trajectory_bytes(loops, cfg.duration, dt, 2 * int(plant.n) + 3 * int(plant.m) + 2),
        f"{cfg.starts} starts of {cfg.duration:g} s at dt = {dt:g} s ({loops} closed loops)",
        "ask for fewer --starts or a shorter --duration",
    )
    if plant.system is None:
        return _black_box_benchmark(model, plant, cfg, progress, peer_models)
    system = plant.system
    multi = is_multi_input(system)
    name = getattr(system, "name", "") or type(system).__name__
    poles_s = _design_poles(cfg, system)
    peers = dict(peer_models(system) if callable(peer_models) else peer_models or {})
    default_wrong = wrong_model is None
    if wrong_model is None and hasattr(system, "uncertain"):
        wrong_model = system.uncertain()
    low, high = (np.asarray(b, dtype=np.float64) for b in system.initial_box)
    m = int(getattr(system, "m", 1))
    region = (  # the training domain of the model the learned law runs on
        TrustRegion.of_model(controlling_model(model))
        if model is not None
        else TrustRegion.unbounded(system.n, m)
    )
    setup = _setup(cfg, poles_s, (low, high), region, m)
    outputs = tuple(system.output_states) if multi else (0,)
    x_eq_nz = _equilibrium_target(cfg, system, name, multi, outputs, low, setup.width)
    notes: list[str] = []

    def controllers(x_eq: np.ndarray) -> dict[str, Any]:
        """The learned and analytic controllers, one design, integrating ``outputs``."""
        shared = {"x_eq": x_eq, "u_limit": np.stack([setup.lo, setup.hi]), "outputs": outputs}
        shared.update(setup.design)
        out: dict[str, Any] = {}
        if model is not None:
            out["learned"] = LinearizingController(model, **{**shared, **cfg.learned_options})
        out["analytic_exact"] = AnalyticController(system, dt, domain=region, **shared)
        if wrong_model is not None:
            out["analytic_wrong"] = AnalyticController(wrong_model, dt, domain=region, **shared)
        out.update(_peer_laws(peers, dt, region, shared, notes))
        return out

    # A wrong model of the caller's is not known to be the same as another call's.
    settings = _analytic_settings(system, dt, cfg, setup, x_eq_nz) if default_wrong else ()
    loops = _Loops(
        system, cfg, setup.x0, setup.width, outputs[0], name, progress,
        _reusable_loops(reuse, settings, region, cfg.u_limit is None), reuse,
    )  # fmt: skip
    for label, target in (("origin", np.zeros(system.n)), ("equilibrium", x_eq_nz)):
        loops.scenario(label, controllers(target), target)
    if cfg.tracking:
        loops.tracking(controllers(x_eq_nz), x_eq_nz, dt)
    scenarios, designs = loops.scenarios, loops.designs
    return setup.result(name, dt, scenarios, designs, notes, tuple(peers), settings, region)


def _equilibrium_target(
    cfg: BenchmarkConfig,
    system: Any,
    name: str,
    multi: bool,
    outputs: tuple[int, ...],
    low: np.ndarray,
    width: np.ndarray,
) -> np.ndarray:
    """The equilibrium scenario's target ``(n,)``: ``cfg.x_eq``, else the system's
    documented one, else the equilibrium with its outputs 60 % across the box."""
    if cfg.x_eq is not None:
        return np.asarray(cfg.x_eq, dtype=np.float64).reshape(-1)
    if multi:
        outs = list(outputs)
        values = EQUILIBRIUM_OUTPUTS.get(name, low[outs] + 0.6 * width[outs])
        return equilibrium_at_outputs(system, values)[0]
    value = EQUILIBRIUM_OUTPUT.get(name, float(low[0] + 0.6 * width[0]))
    return equilibrium_at(system, value)[0]


@dataclass
class _Loops:
    """The closed loops of one benchmark: every scenario's, from the same starts, each run
    here or taken from ``reuse`` where :func:`_reusable_loops` allows it."""

    system: Any
    cfg: BenchmarkConfig
    x0: np.ndarray
    width: np.ndarray
    output: int
    name: str
    progress: Callable[[str], None] | None
    reused: dict[tuple[str, str], ClosedLoopResult]
    reuse: ControlBenchmark | None
    scenarios: list[ScenarioResult] = field(default_factory=list)
    designs: dict[str, dict[str, Any]] = field(default_factory=dict)

    def _loop(self, label: str, key: str, ctrl: Any) -> ClosedLoopResult:
        if self.progress:
            self.progress(f"{self.name} {label}: {key}")
        cfg = self.cfg
        return simulate_closed_loop(
            self.system, ctrl, self.x0, cfg.duration, substeps=cfg.substeps, on_blowup="mark"
        )

    def scenario(self, label: str, controllers: dict[str, Any], target: np.ndarray) -> None:
        """Regulation to ``target`` ``(n,)`` by each controller; their designs recorded."""
        runs, metrics = {}, {}
        for key, ctrl in controllers.items():
            if (label, key) in self.reused:
                runs[key] = self.reused[label, key]
                self.designs[f"{label}/{key}"] = dict(self.reuse.designs[f"{label}/{key}"])  # type: ignore[union-attr]
            else:
                self.designs[f"{label}/{key}"] = ctrl.describe()
                if not is_multi_input(self.system):
                    poles = _poles_on_plant(self.system, ctrl, target)
                    self.designs[f"{label}/{key}"]["poles_on_plant"] = poles
                runs[key] = self._loop(label, key, ctrl)
            metrics[key] = loop_metrics(
                runs[key], target, self.width, self.cfg.radius, output=self.output
            )
        self.scenarios.append(ScenarioResult(label, target, runs, metrics))

    def tracking(self, controllers: dict[str, Any], x_eq: np.ndarray, dt: float) -> None:
        """Tracking of a sine on the output around ``x_eq`` (5 % of the box, 1 Hz)."""
        system, output = self.system, self.output
        times = np.arange(round(self.cfg.duration / dt) + 1) * dt
        ref = SineReference(float(x_eq[output]), 0.05 * float(self.width[output]), 1.0)
        if is_multi_input(system):
            x_ref = reference_states_multi(system, ref, times, x_eq)
        else:
            x_ref = reference_states(system, ref, times)
        runs, metrics = {}, {}
        for key, ctrl in controllers.items():
            if ("tracking", key) in self.reused:
                runs[key] = self.reused["tracking", key]
            else:
                runs[key] = self._loop("tracking", key, _Tracking(ctrl, x_ref))
            metrics[key] = loop_metrics(
                runs[key], x_ref, self.width, self.cfg.radius, tracking=True, output=output
            )
        self.scenarios.append(ScenarioResult("tracking", x_eq, runs, metrics, reference=x_ref))


#: The controllers whose loops a benchmark may take from another (:func:`_reusable_loops`).
_REUSABLE = ("analytic_exact", "analytic_wrong")


def _analytic_settings(
    system: Any, dt: float, cfg: BenchmarkConfig, setup: _Setup, x_eq: np.ndarray
) -> tuple[Any, ...]:
    """Everything the analytic controllers' loops depend on, as comparable values: the
    system, the hold period, the run's settings, the starts, the saturation and the design
    (not the trust region: only their flags depend on it, see :func:`_reusable_loops`)."""

    def raw(value: Any) -> bytes:
        return np.asarray(value, dtype=np.float64).tobytes()

    poles = setup.poles_s
    design = None if poles is None else raw(np.asarray(poles, dtype=complex).view(np.float64))
    lqr = None if cfg.lqr is None else (raw(cfg.lqr[0]), raw(cfg.lqr[1]))
    return (
        repr(system),
        float(dt),
        float(cfg.duration),
        int(cfg.substeps),
        float(cfg.radius),
        bool(cfg.tracking),
        raw(setup.x0),
        raw(setup.lo),
        raw(setup.hi),
        raw(x_eq),
        design,
        lqr,
    )


def _reusable_loops(
    reuse: ControlBenchmark | None,
    settings: tuple[Any, ...],
    region: TrustRegion,
    saturated_at_region: bool,
) -> dict[tuple[str, str], ClosedLoopResult]:
    """``(scenario, controller) -> loop`` of ``reuse``'s analytic controllers, where its
    settings are ``settings`` (nothing otherwise), flagged against ``region``.

    The flags are the only part of a loop that depends on the trust region. Under another
    one they are set again: a state outside the box, or an input the law asked for outside
    the training range, which with the saturation at that range (``saturated_at_region``)
    is an input the saturation clipped. With another saturation the region must be the same.
    """
    if reuse is None or not settings or reuse.settings != settings or reuse.region is None:
        return {}
    same = _same_region(reuse.region, region)
    if not same and not saturated_at_region:
        return {}
    return {
        (sc.name, key): sc.runs[key] if same else _flagged(sc.runs[key], region)
        for sc in reuse.scenarios
        for key in _REUSABLE
        if key in sc.runs
    }


def _same_region(a: TrustRegion, b: TrustRegion) -> bool:
    return all(
        np.array_equal(np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64))
        for p, q in ((a.x_min, b.x_min), (a.x_max, b.x_max), (a.u_min, b.u_min), (a.u_max, b.u_max))
    )


def _flagged(run: ClosedLoopResult, region: TrustRegion) -> ClosedLoopResult:
    """``run`` with its trust-region flags against ``region``, its saturation being that
    region's input range (so an input outside the range is an input clipped)."""
    if run.out_of_domain is None or run.saturated is None:
        return run
    with np.errstate(invalid="ignore"):  # NaN states after a blow-up: never flagged
        x_out = region.outside(run.x.reshape(-1, run.x.shape[-1])).reshape(run.x.shape)
    clipped = run.saturated if run.saturated.ndim == 2 else run.saturated.any(axis=-1)
    return dataclasses.replace(run, out_of_domain=x_out.any(axis=-1) | clipped)


def _poles_on_plant(system: Any, ctrl: Any, x_eq: np.ndarray) -> Any:
    """:func:`~flinn.evaluation.plant_poles.plant_loop_poles` as ``[[re, im], ...]`` (1/s),
    or the one-line reason there is none (a plant that is not smooth at ``x_eq``)."""
    try:
        poles = plant_loop_poles(system, ctrl, x_eq)
    except ControlError as exc:
        return str(exc)
    return [[float(p.real), float(p.imag)] for p in sorted(poles, key=lambda p: p.real)]


def _hold_period(model: Any, system: Any, cfg: BenchmarkConfig) -> float:
    """The model's period, else ``cfg.dt``, else the system's paper sampling period (or a
    plant's own period)."""
    if model is not None:
        return float(model.dt)
    if cfg.dt is not None:
        return float(cfg.dt)
    paper = getattr(system, "paper", None)
    if paper is None and isinstance(getattr(system, "dt", None), (int, float)):
        return float(system.dt)
    if paper is None:
        raise ControlError("without a learned model give BenchmarkConfig.dt (the hold period)")
    return float(paper.dt)


def _black_box_benchmark(
    model: Any,
    plant: Any,
    cfg: BenchmarkConfig,
    progress: Callable[[str], None] | None,
    peer_models: Mapping[str, Any] | Callable[[Any], Mapping[str, Any]] | None = None,
) -> ControlBenchmark:
    """The benchmark on a plant without a known model: the learned controller, beside the
    textbook law of each data-only peer model (``peer_models``, or a function of the plant
    that returns them), integrating the learned controller's outputs.

    There is no analytic law (it needs ``f`` and ``g``), no plant-linearized poles and no
    tracking reference (a reference *state* trajectory needs the model), so it runs the
    regulation to the origin (where it lies in the start box) and, when ``cfg.x_eq`` is
    given, to that state; starts and box widths come from
    :func:`~flinn.evaluation.plant_targets.start_box`.
    """
    if model is None:
        raise ControlError(f"plant {plant.name!r} has no known model: give a learned model")
    poles_s = _design_poles(cfg, plant)
    m = plant.m
    region = TrustRegion.of_model(controlling_model(model))
    box = start_box(plant, model)
    plan, notes = _black_box_plan(plant, cfg, box, model)
    setup = _setup(cfg, poles_s, box, region, m)
    width, x0 = setup.width, setup.x0
    limit = np.stack([setup.lo, setup.hi])
    if cfg.tracking:
        notes.append("tracking skipped: its reference states need the plant's model")
    peers = dict(peer_models(plant) if callable(peer_models) else peer_models or {})
    scenarios, designs = [], {}
    for label, target in plan:
        shared = {"x_eq": target, "u_limit": limit, **setup.design}
        ctrl = LinearizingController(model, **{**shared, **cfg.learned_options})
        laws = {"outputs": ctrl.outputs, **shared}
        controllers = {"learned": ctrl, **_peer_laws(peers, float(model.dt), region, laws, notes)}
        designs[f"{label}/learned"] = ctrl.describe()
        if label == "equilibrium":
            notes.extend(steady_state_note(model, target, ctrl.outputs, width, plant))
        runs, metrics = {}, {}
        for key, law in controllers.items():
            if progress:
                progress(f"{plant.name} {label}: {key}")
            runs[key] = simulate_closed_loop(plant, law, x0, cfg.duration, on_blowup="mark")
            metrics[key] = loop_metrics(
                runs[key], target, width, cfg.radius, output=int(ctrl.outputs[0])
            )
        scenarios.append(ScenarioResult(label, target, runs, metrics))
    return setup.result(plant.name, float(model.dt), scenarios, designs, notes, tuple(peers))


def _peer_laws(
    peers: dict[str, Any], dt: float, region: TrustRegion, design: dict[str, Any], notes: list[str]
) -> dict[str, Any]:
    """The textbook law of each peer model with the shared ``design``; a peer whose model
    has no linearization there is dropped from ``peers`` with a line in ``notes``."""
    laws = {}
    for key, peer in list(peers.items()):
        try:
            laws[key] = AnalyticController(peer, dt, domain=region, **design)
        except ControlError as exc:
            notes.append(f"{key} left out: its model has no linearization here ({exc})")
            peers.pop(key)
    return laws


def _black_box_plan(
    plant: Any, cfg: BenchmarkConfig, box: tuple[np.ndarray, np.ndarray], model: Any
) -> tuple[list[tuple[str, np.ndarray]], list[str]]:
    """The black-box benchmark's scenarios ``(label, target (n,))`` and its notes: the
    origin where it lies in the start ``box`` (a process's levels never reach 0), and
    ``cfg.x_eq``; where neither is there, ``model``'s mid-range steady state
    (:func:`~flinn.evaluation.plant_targets.mid_range_target`)."""
    n = plant.n
    notes = [f"{plant.name}: no known model, so no analytic law to compare with"]
    plan: list[tuple[str, np.ndarray]] = []
    low, high = box
    outside = [plant.state_names[i] for i in np.flatnonzero((low > 0.0) | (high < 0.0))]
    if outside:
        notes.append(f"the origin lies outside the plant's box in {outside}: no origin scenario")
    else:
        plan.append(("origin", np.zeros(n)))
    if cfg.x_eq is not None:
        x_eq = np.asarray(cfg.x_eq, dtype=np.float64).reshape(-1)
        if x_eq.shape != (n,):
            raise ControlError(f"x_eq: give {n} values, got {x_eq.size}")
        plan.append(("equilibrium", x_eq))
    elif outside:
        x_eq = mid_range_target(model, plant)
        notes.append(
            "no --x-eq: the equilibrium scenario regulates to the learned model's steady state "
            f"with its outputs mid-range, x = {np.round(x_eq, 4).tolist()}"
        )
        plan.append(("equilibrium", x_eq))
    else:
        notes.append("no --x-eq: the non-zero equilibrium scenario is skipped")
    return plan, notes
