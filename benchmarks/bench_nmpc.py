"""Time the nonlinear MPC of the true C3 (the MPC comparison's anchor) per solve, in closed loop.

The comparison's set-up for C3 (``flinn control --system c3 --mpc 1.0 --lqr 10 1 10 1 0.1
--u-limit 5 --x-limit x4 2``): 20 moves of 50 ms (10 samples of 5 ms), Q = diag(10, 1, 10, 1),
R = 0.1, |u| <= 5, |x4| <= 2, RK4 steps of at most 10 ms in the prediction. Runs the first
``--starts`` of the comparison's seeded starts for ``--seconds`` and prints, per solve, IPOPT's
iterations, its wall time and where it went (CasADi's per-function timers), and writes the
applied inputs and the realized cost to ``--out`` (a .npz) so that two versions can be
compared on the same starts (``--json``: the figures and the inputs, for docs/mpc_notes.md).
``--first-plans L ...``: instead, each start's first (cold) solve with ``|x4| <= L``, its
IPOPT status and its planned peak ``|x4|`` (does the limit hold from there?).

    PYTHONPATH=src python benchmarks/bench_nmpc.py --starts 2 --seconds 2 --json after.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import casadi
import numpy as np
import torch

from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.evaluation.control_benchmark import benchmark_starts
from flinn.evaluation.nmpc import TrueModelNMPC
from flinn.systems import C3

torch.set_num_threads(1)
TIMERS = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")


class _Recorded:
    """The NMPC's IPOPT solver, with each solve's statistics kept."""

    def __init__(self, solver: object, verbose: bool) -> None:
        self.solver, self.stats_seen, self.verbose = solver, [], verbose

    def __call__(self, **kwargs: object) -> object:
        start = time.perf_counter()
        out = self.solver(**kwargs)
        stats = self.solver.stats()
        self.stats_seen.append(stats)
        if self.verbose:
            print(
                f"solve {len(self.stats_seen)}: {stats['iter_count']} iterations, "
                f"{1e3 * (time.perf_counter() - start):.1f} ms, {stats['return_status']}",
                flush=True,
            )
        return out

    def stats(self) -> dict:
        return self.solver.stats()


def _option(item: str) -> tuple[str, object]:
    name, _, value = item.partition("=")
    for kind in (int, float):
        try:
            return name, kind(value)
        except ValueError:
            pass
    return name, value


def _timed_nlpsol(name: str, plugin: str, nlp: dict, opts: dict) -> object:
    """casadi.nlpsol with CasADi's per-function timers on."""
    return _NLPSOL(name, plugin, nlp, {**opts, "record_time": True})


_NLPSOL = casadi.nlpsol
casadi.nlpsol = _timed_nlpsol
Q, R, DT, PERIOD, MOVES = np.diag([10.0, 1.0, 10.0, 1.0]), np.array([[0.1]]), 0.005, 10, 20


def _nmpc(limit: float, given: dict) -> TrueModelNMPC:
    x_lo, x_hi = np.array([-np.inf] * 3 + [-limit]), np.array([np.inf] * 3 + [limit])
    extra = {"ipopt_options": given} if given else {}
    return TrueModelNMPC(
        C3(), DT, PERIOD, MOVES, Q, R, (-5.0, 5.0), x_lo, x_hi, np.zeros(4), **extra
    )


def closed_loop(args: argparse.Namespace, given: dict) -> dict:
    """Every start's loop in turn; the figures per solve over all of them."""
    nmpc = _nmpc(2.0, given)
    nmpc._solver = _Recorded(nmpc._solver, args.verbose)
    us, costs = [], []
    for x in benchmark_starts(C3(), 20, 0)[: args.starts]:
        nmpc.reset(1)
        result = simulate_closed_loop(C3(), nmpc, x[None], args.seconds)
        dx, du = result.x[0, :-1], result.u[0, :-1] - nmpc.u_eq[0]
        costs.append(float((np.einsum("ki,ij,kj->k", dx, Q, dx) + 0.1 * du**2).sum() * DT))
        us.append(result.u[0].tolist())
    stats = nmpc._solver.stats_seen
    iters = np.array([s["iter_count"] for s in stats])
    wall = np.array([s["t_wall_total"] for s in stats]) * 1e3
    total = wall.sum() / 1e3
    statuses = [s["return_status"] for s in stats]
    return {
        "solves": len(stats),
        "statuses": {k: statuses.count(k) for k in sorted(set(statuses))},
        "iterations": {"median": float(np.median(iters)), "mean": float(iters.mean()),
                       "max": int(iters.max())},
        "solve_ms": {"median": float(np.median(wall)), "mean": float(wall.mean()),
                     "p99": float(np.percentile(wall, 99)), "max": float(wall.max())},
        "total_s": float(total),
        "ms_per_iteration": float(wall.sum() / max(iters.sum(), 1)),
        "share_of_time": {name: float(sum(s.get(f"t_wall_{name}", 0.0) for s in stats) / total)
                          for name in TIMERS},
        "realized_cost": costs,
        "u": us,
    }  # fmt: skip


def first_plan_record(nmpc: TrueModelNMPC, starts: np.ndarray, state: int, name: str,
                      limit: float) -> dict:  # fmt: skip
    """Each start's first (cold) solve of ``nmpc`` (its limit ``|x[state]| <= limit``):
    IPOPT's statuses and the planned peaks ``|x[state]|`` (lists of ``len(starts)``, keys
    ``statuses`` and ``planned_peak_NAME``), with a line printed."""
    statuses, peaks = [], []
    n = starts.shape[1]
    for x in starts:
        nmpc.reset(1)
        nmpc(x[None])
        statuses.append(nmpc._solver.stats()["return_status"])
        plan = np.asarray(nmpc._warm[0]["x0"][: (nmpc.moves + 1) * n]).reshape(-1, n)
        peaks.append(float(np.abs(plan[:, state]).max()))
    infeasible = sum(s == "Infeasible_Problem_Detected" for s in statuses)
    print(f"|{name}| <= {limit:g}: {infeasible}/{len(starts)} first plans infeasible; planned "
          f"peak |{name}| {np.round(peaks, 2).tolist()}", flush=True)  # fmt: skip
    return {"statuses": statuses, f"planned_peak_{name}": peaks}


def first_plans(limits: list[float], given: dict) -> dict:
    """Per limit: each start's first solve's status and planned peak ``|x4|``."""
    starts = benchmark_starts(C3(), 20, 0)
    return {
        str(limit): first_plan_record(_nmpc(limit, given), starts, 3, "x4", limit)
        for limit in limits
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--starts", type=int, default=3)
    p.add_argument("--seconds", type=float, default=1.0)
    p.add_argument("--json", default=None)
    p.add_argument("--verbose", action="store_true", help="a line per solve")
    p.add_argument("--opt", action="append", default=[], help="an IPOPT option, NAME=VALUE")
    p.add_argument("--label", default="", help="which code ran (written to --json)")
    p.add_argument("--first-plans", type=float, nargs="+", default=None, metavar="L")
    args = p.parse_args()
    torch.set_num_threads(1)
    given = dict(_option(item) for item in args.opt)
    if args.first_plans:
        out = first_plans(args.first_plans, given)
    else:
        out = closed_loop(args, given)
        print(json.dumps({k: v for k, v in out.items() if k != "u"}, indent=1))
    if args.json:
        made = {"command": "python " + " ".join(sys.argv), "label": args.label}
        made["ipopt_options"] = given
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({**made, **out}, handle, indent=1)


if __name__ == "__main__":
    main()
