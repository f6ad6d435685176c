"""Constrained control compared on the true system: the learned MPC, the nonlinear MPC of the
true model (the anchor), Koopman MPC (the same QP on a fitted EDMDc peer, :mod:`~flinn.
evaluation.koopman_mpc`) and today's saturated linear law, from the same seeded starts,
with the same weights, limits, horizon and sample period. On a plant without a known model
(:mod:`flinn.plants`) there is no nonlinear MPC: the starts come from the plant's start box
(:func:`~flinn.evaluation.plant_targets.start_box`) and ``u_eq`` is the learned model's
steady input at ``x_eq`` (said in :attr:`MPCComparison.notes`).

For each controller, per start: the realized cost ``sum_k ((x_k - x_eq)' Q (x_k - x_eq) +
(u_k - u_eq)' R (u_k - u_eq)) dt`` over the run (``u_eq`` the true plant's equilibrium
input), the largest violation of the input limit and of every state limit (absolute and in
percent of the limit's width), settling time and offset (as :func:`~flinn.evaluation.
control_benchmark.loop_metrics`: 1 % of the training box), and the time per solve (median
and p99; the learned MPC's QP also in CPU time, which excludes waiting for a core).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ControlError
from ..feedback import LinearizingController
from ..feedback.mpc import MPCController
from ..plants import as_plant
from .closed_loop import ClosedLoopResult, simulate_closed_loop
from .control_benchmark import box_starts, loop_metrics
from .koopman_mpc import KoopmanMPC
from .nmpc import TrueModelNMPC, equilibrium_input
from .plant_targets import mid_range_target, start_box

__all__ = [
    "ComparisonConfig",
    "ControllerReport",
    "MPCComparison",
    "compare_mpc",
    "comparison_lines",
    "parse_x_limits",
]


@dataclass(frozen=True)
class ComparisonConfig:
    """What the comparison runs: ``Q (n, n)``, ``R`` (a number, or ``m`` values: one per
    input), the input limit (every input: ``L`` for ``|u| <= L``, or ``(lo, hi)``),
    state limits ``{index: L or (lo, hi)}``, the horizon and move period (s), the target, the
    run length (s), the number of seeded starts (drawn as the control benchmark draws them).
    ``period_s`` None: a twentieth of the horizon, rounded to the model's sample period.
    ``mpc_hold``: what the learned MPC holds between its solves, as
    :class:`~flinn.feedback.mpc.MPCController`'s ``hold`` (``"v"``, the default: the move its
    prediction holds, or ``"u"``); ``mpc_input_model`` its ``input_model``."""

    Q: Any
    R: Any
    u_limit: float | tuple[float, float]
    horizon_s: float = 1.0
    period_s: float | None = None
    x_limits: dict[int, Any] | None = None
    x_eq: tuple[float, ...] | None = None
    duration: float = 5.0
    starts: int = 20
    seed: int = 0
    nonlinear: bool = True
    mpc_hold: str = "v"
    mpc_input_model: str = "tangent"


@dataclass
class ControllerReport:
    """One controller's figures, per start where an array.

    Attributes:
        cost: ``(N,)`` realized cost; u_violation: ``(N,)`` largest ``|u|`` beyond the limit;
        x_violation: ``{state: (N,)}`` beyond its limit; x_violation_pct: the same in % of
        the limit's width (a one-sided limit: of ``|limit|``); x_at_limit: ``{state: (N,)}``
        True where the run came within 1 % of the width of a limit (it binds there);
        settling, offset: ``(N,)`` s and
        box widths; solve_ms: wall time per solve, ms; solve_cpu_ms: CPU time per QP (MPC);
        fallbacks: samples a loop ran the fallback law; failures: solves not optimal.
    """

    cost: np.ndarray
    u_violation: np.ndarray
    x_violation: dict[int, np.ndarray]
    x_violation_pct: dict[int, np.ndarray]
    x_at_limit: dict[int, np.ndarray]
    settling: np.ndarray
    offset: np.ndarray
    solve_ms: np.ndarray
    solve_cpu_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fallbacks: int = 0
    failures: int = 0

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures over the starts."""

        def pct(a: np.ndarray, q: float) -> float | None:
            return float(np.percentile(a, q)) if a.size else None

        return {
            "cost_mean": float(np.mean(self.cost)),
            "u_violation_max": float(np.max(self.u_violation)),
            "x_violation_max": {str(i): float(np.max(v)) for i, v in self.x_violation.items()},
            "x_violation_pct_max": {
                str(i): float(np.max(v)) for i, v in self.x_violation_pct.items()
            },
            "x_at_limit_starts": {str(i): int(np.sum(v)) for i, v in self.x_at_limit.items()},
            "settling_median_s": float(np.median(self.settling)),
            "settled": int(np.isfinite(self.settling).sum()),
            "offset_max": float(np.max(self.offset)),
            "solve_ms_median": pct(self.solve_ms, 50),
            "solve_ms_p99": pct(self.solve_ms, 99),
            "solve_cpu_ms_median": pct(self.solve_cpu_ms, 50),
            "solve_cpu_ms_p99": pct(self.solve_cpu_ms, 99),
            "fallbacks": self.fallbacks,
            "failures": self.failures,
        }


@dataclass
class MPCComparison:
    """The reports by controller name (``mpc``, ``linear``, ``nmpc``, ``koopman``), the starts
    and the traces."""

    config: ComparisonConfig
    x0: np.ndarray
    reports: dict[str, ControllerReport]
    results: dict[str, ClosedLoopResult]
    notes: list[str] = field(default_factory=list)

    def cost_ratio(self, name: str, anchor: str = "nmpc") -> np.ndarray:
        """Per start, ``cost[name] / cost[anchor]``."""
        return self.reports[name].cost / self.reports[anchor].cost

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {name: r.summary() for name, r in self.reports.items()}
        if "nmpc" in self.reports:
            for name in self.reports:
                if name != "nmpc":
                    ratio = self.cost_ratio(name)
                    out[name]["cost_ratio_to_nmpc"] = {
                        "total": float(
                            self.reports[name].cost.sum() / self.reports["nmpc"].cost.sum()
                        ),  # noqa: E501
                        "median": float(np.median(ratio)),
                        "max": float(np.max(ratio)),
                    }
        return out


class _Timed:
    """A controller whose calls are timed, and whose MPC solve times are collected."""

    def __init__(self, ctrl: Any) -> None:
        self.ctrl, self.dt = ctrl, ctrl.dt
        self.call_seconds: list[float] = []
        self.qp_wall: list[float] = []
        self.qp_cpu: list[float] = []
        self.fallbacks = 0

    @property
    def last_flags(self) -> Any:
        return getattr(self.ctrl, "last_flags", None)

    def reset(self, batch: int) -> None:
        self.ctrl.reset(batch)

    def __call__(self, x: Any) -> Any:
        start = time.perf_counter()
        u = self.ctrl(x)
        self.call_seconds.append(time.perf_counter() - start)
        step = getattr(self.ctrl, "last_step", None)
        if step is not None:
            if step.solved:
                self.qp_wall.extend(step.solve_seconds.tolist())
                self.qp_cpu.extend(step.solve_cpu_seconds.tolist())
            self.fallbacks += int(step.fallback.sum())
        return u


def _realized_cost(
    result: ClosedLoopResult, q: np.ndarray, r: np.ndarray, x_eq, u_eq
) -> np.ndarray:  # type: ignore[no-untyped-def]  # noqa: E501
    """``(N,)`` the stage cost summed over the run, times ``dt``; ``r`` ``(m, m)`` (or a
    number for one input)."""
    r = np.atleast_2d(np.asarray(r, dtype=np.float64))
    dx = result.x[:, :-1] - x_eq
    du = result.u[:, :-1].reshape(dx.shape[0], dx.shape[1], -1) - u_eq
    stage = np.einsum("nki,ij,nkj->nk", dx, q, dx) + np.einsum("nki,ij,nkj->nk", du, r, du)
    return stage.sum(axis=1) * result.dt


def _input_box(u_limit: float | tuple[float, float], m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(lo (m,), hi (m,))`` of a comparison's ``u_limit``: ``L`` for ``[-L, L]``, or
    ``(lo, hi)``, on every input."""
    given = np.asarray(u_limit, dtype=np.float64).reshape(-1)
    lo, hi = (-given[0], given[0]) if given.size == 1 else (given[0], given[1])
    return np.full(m, lo), np.full(m, hi)


def _input_weight(r: Any, m: int) -> np.ndarray:
    """``R`` as ``(m, m)``: a number for every input, or ``m`` diagonal values."""
    values = np.asarray(r, dtype=np.float64).reshape(-1)
    return np.diag(np.broadcast_to(values, (m,)))


def _report(result, cfg, q, r, x_eq, u_eq, x_lo, x_hi, width, solve_ms, cpu_ms, fb, fail):  # type: ignore[no-untyped-def]  # noqa: E501
    metrics = loop_metrics(result, x_eq, width, radius=0.01)
    lo, hi = _input_box(cfg.u_limit, 1 if result.u.ndim == 2 else result.u.shape[-1])
    over = np.maximum(np.maximum(result.u - hi, lo - result.u), 0.0).reshape(len(result.u), -1)
    u_violation = np.nanmax(over, axis=1)
    x_violation, x_pct, at_limit = {}, {}, {}
    for i in np.flatnonzero(np.isfinite(x_lo) | np.isfinite(x_hi)):
        xi = result.x[:, :, i]
        over = np.nanmax(np.maximum(np.maximum(xi - x_hi[i], x_lo[i] - xi), 0.0), axis=1)
        span = (
            x_hi[i] - x_lo[i]
            if math.isfinite(x_hi[i] - x_lo[i])
            else max(abs(x_lo[i]), abs(x_hi[i]))
        )  # noqa: E501
        x_violation[int(i)], x_pct[int(i)] = over, 100.0 * over / span
        near = np.maximum(xi - x_hi[i], x_lo[i] - xi) >= -0.01 * span
        at_limit[int(i)] = np.any(near, axis=1)
    return ControllerReport(
        cost=_realized_cost(result, q, r, x_eq, u_eq),
        u_violation=u_violation,
        x_violation=x_violation,
        x_violation_pct=x_pct,
        x_at_limit=at_limit,
        settling=metrics.settling_time,
        offset=metrics.offset,
        solve_ms=np.asarray(solve_ms) * 1e3,
        solve_cpu_ms=np.asarray(cpu_ms) * 1e3,
        fallbacks=fb,
        failures=fail,
    )


def compare_mpc(
    model: Any,
    system: Any,
    config: ComparisonConfig,
    progress: Callable[[str], None] | None = None,
    koopman: Any = None,
) -> MPCComparison:
    """Run the learned MPC, the saturated linear law (``LinearizingController(lqr=(Q,
    R))``, integral action as by default), the true model's nonlinear MPC
    (``config.nonlinear``) and, given a fitted EDMDc peer ``koopman`` (fit on the model's
    training data, at ``model.dt``), Koopman MPC on the true ``system``; see the module
    docstring."""
    say = progress or (lambda _msg: None)
    cfg = config
    m = int(getattr(model, "m", 1))
    q = np.asarray(cfg.Q, dtype=np.float64)
    r = _input_weight(cfg.R, m)
    plant = as_plant(system, float(model.dt))
    known = plant.system  # None: a black box (no nonlinear MPC, no true equilibrium input)
    low, high = (
        (np.asarray(b, dtype=np.float64) for b in known.initial_box)
        if known is not None
        else start_box(plant, model)
    )
    notes: list[str] = []
    if cfg.x_eq is not None:
        x_eq = np.asarray(cfg.x_eq, np.float64)
    elif ((low > 0.0) | (high < 0.0)).any():  # a black box whose box leaves out the origin
        x_eq = mid_range_target(model, plant)
        notes.append(
            "no --x-eq: regulating to the learned model's steady state with its outputs "
            f"mid-range, x = {np.round(x_eq, 4).tolist()}"
        )
    else:
        x_eq = np.zeros(plant.n)
    x0 = box_starts(low, high, cfg.starts, cfg.seed)
    width = high - low
    period = cfg.period_s
    if period is None:
        period = max(1, round(cfg.horizon_s / 20 / model.dt)) * model.dt
    u_lo, u_hi = _input_box(cfg.u_limit, m)
    limit = (float(u_lo[0]), float(u_hi[0])) if m == 1 else np.stack([u_lo, u_hi])
    mpc = MPCController(
        model, cfg.horizon_s, q, r, limit, x_limits=cfg.x_limits, x_eq=x_eq, period=period,
        hold=cfg.mpc_hold, input_model=cfg.mpc_input_model,
    )  # fmt: skip
    outputs = mpc.settings.outputs
    x_lo, x_hi = mpc.settings.x_lo, mpc.settings.x_hi
    if known is not None:
        u_eq = equilibrium_input(known, x_eq)
    else:
        u_eq = _model_equilibrium_input(mpc, x_eq)
        notes.append(
            f"{plant.name}: no known model, so no nonlinear MPC; the cost weighs u - u_eq with "
            f"the learned model's steady input at x_eq, u_eq = {np.round(u_eq, 6).tolist()}"
        )
    lqr = (q, r if m > 1 else float(r[0, 0]))
    controllers: dict[str, Any] = {
        "mpc": mpc,
        "linear": LinearizingController(
            model, lqr=lqr, x_eq=x_eq, u_limit=limit, **({"outputs": outputs} if m > 1 else {})
        ),
    }
    if cfg.nonlinear and known is not None:
        controllers["nmpc"] = TrueModelNMPC(
            known, model.dt, mpc.settings.period, mpc.moves, q, r,
            (u_lo, u_hi), x_lo, x_hi, x_eq,
        )  # fmt: skip
    if koopman is not None:
        controllers["koopman"] = KoopmanMPC(
            koopman, model.dt, cfg.horizon_s, q, r, (u_lo, u_hi),
            x_limits=cfg.x_limits, x_eq=x_eq, period=period, outputs=outputs,
        )  # fmt: skip
    reports, results = {}, {}
    for name, ctrl in controllers.items():
        say(f"running {name} on {plant.name}: {cfg.starts} starts, {cfg.duration:g} s")
        timed = _Timed(ctrl)
        start = time.perf_counter()
        result = simulate_closed_loop(plant, timed, x0, cfg.duration, on_blowup="mark")
        say(f"  {name}: {time.perf_counter() - start:.1f} s")
        if name in ("mpc", "koopman"):
            solve, cpu, fail = timed.qp_wall, timed.qp_cpu, 0
        elif name == "nmpc":
            solve, cpu, fail = ctrl.solve_seconds, [], ctrl.failures
        else:
            # The law is one batched call for every loop: its time per loop.
            solve, cpu, fail = np.asarray(timed.call_seconds) / cfg.starts, [], 0
        results[name] = result
        reports[name] = _report(
            result, cfg, q, r, x_eq, u_eq, x_lo, x_hi, width, solve, cpu, timed.fallbacks, fail
        )
    return MPCComparison(cfg, x0, reports, results, notes)


def _model_equilibrium_input(mpc: MPCController, x_eq: np.ndarray) -> np.ndarray:
    """The learned model's steady input at ``x_eq``: ``alpha + beta v_eq`` ``(m,)``, or a
    number for one input."""
    alpha, beta = mpc.maps.alpha_beta(x_eq[None])
    u_eq = alpha[0] + beta[0] @ mpc.core.v_eq
    return u_eq if mpc.m > 1 else float(u_eq[0])  # type: ignore[return-value]


def parse_x_limits(given: list[list[str]] | None, system: Any) -> dict[int, Any] | None:
    """``--x-limit STATE L`` or ``--x-limit STATE LO HI`` (repeated) as ``{index: limit}``;
    ``STATE`` is a state's name (``x2``) or its 1-based number."""
    if not given:
        return None
    names = list(getattr(system, "state_names", ()))
    out: dict[int, Any] = {}
    for item in given:
        state, *values = item
        if state in names:
            index = names.index(state)
        elif state.isdigit() and 1 <= int(state) <= system.n:
            index = int(state) - 1
        else:
            raise ControlError(
                f"--x-limit: unknown state {state!r} (one of {', '.join(names)} or 1..{system.n})"
            )
        try:
            numbers = [float(v) for v in values]
        except ValueError:
            raise ControlError(f"--x-limit {state}: limits must be numbers, got {values}") from None
        if len(numbers) not in (1, 2):
            raise ControlError(f"--x-limit {state}: give L (|x| <= L) or LO HI, got {values}")
        out[index] = numbers[0] if len(numbers) == 1 else tuple(numbers)
    return out


def comparison_lines(comparison: MPCComparison) -> list[str]:
    """One line per controller: cost (and its ratio to the nonlinear MPC), violations,
    settling, offset and time per solve."""
    summary = comparison.to_dict()
    lines = [f"  note: {note}" for note in comparison.notes]
    for name, s in summary.items():
        ratio = s.get("cost_ratio_to_nmpc")
        shown = f" ({ratio['total']:.3f}x nmpc, median {ratio['median']:.3f}x)" if ratio else ""
        x_viol = ", ".join(f"x{int(i) + 1} {v:.2g}%" for i, v in s["x_violation_pct_max"].items())
        cpu = s["solve_cpu_ms_median"]
        cpu_text = f", QP cpu {cpu:.3g}/{s['solve_cpu_ms_p99']:.3g} ms" if cpu is not None else ""
        lines.append(
            f"  {name:7s} cost {s['cost_mean']:.4g}{shown}; max |u| over limit "
            f"{s['u_violation_max']:.2g}{'; x over limit ' + x_viol if x_viol else ''}; "
            f"settled {s['settled']}/{len(comparison.x0)}, median {s['settling_median_s']:.3g} s,"
            f" offset {s['offset_max']:.2g} box; solve median/p99 {s['solve_ms_median']:.3g}/"
            f"{s['solve_ms_p99']:.3g} ms{cpu_text}; fallbacks {s['fallbacks']}, "
            f"failures {s['failures']}"
        )
    return lines
