"""Time the nonlinear MPC of the true C3 (the MPC comparison's anchor) per solve, in closed loop.

The comparison's set-up for C3 (``flinn control --system c3 --mpc 1.0 --lqr 10 1 10 1 0.1
--u-limit 5 --x-limit x4 2``): 20 moves of 50 ms (10 samples of 5 ms), Q = diag(10, 1, 10, 1),
R = 0.1, |u| <= 5, |x4| <= 2, RK4 steps of at most 10 ms in the prediction. Runs the first
``--starts`` of the comparison's seeded starts for ``--seconds`` and prints, per solve, IPOPT's
iterations, its wall time and where it went (CasADi's per-function timers), and writes the
applied inputs and the realized cost to ``--out`` (a .npz) so that two versions can be
compared on the same starts.

    PYTHONPATH=src python benchmarks/bench_nmpc.py --starts 3 --seconds 1 --out new.npz
"""

from __future__ import annotations

import argparse
import time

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


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--starts", type=int, default=3)
    p.add_argument("--seconds", type=float, default=1.0)
    p.add_argument("--out", default=None)
    p.add_argument("--verbose", action="store_true", help="a line per solve")
    p.add_argument("--opt", action="append", default=[], help="an IPOPT option, NAME=VALUE")
    args = p.parse_args()
    system = C3()
    q, r = np.diag([10.0, 1.0, 10.0, 1.0]), np.array([[0.1]])
    x_lo, x_hi = np.array([-np.inf] * 3 + [-2.0]), np.array([np.inf] * 3 + [2.0])
    start = time.perf_counter()
    given = dict(_option(item) for item in args.opt)
    extra = {"ipopt_options": given} if given else {}
    nmpc = TrueModelNMPC(
        system, 0.005, 10, 20, q, r, (-5.0, 5.0), x_lo, x_hi, np.zeros(4), **extra
    )
    print(f"build: {time.perf_counter() - start:.2f} s")
    nmpc._solver = _Recorded(nmpc._solver, args.verbose)
    x0 = benchmark_starts(system, 20, 0)[: args.starts]
    # One loop at a time: the NMPC solves its loops one after another anyway.
    us, costs = [], []
    for x in x0:
        nmpc.reset(1)
        result = simulate_closed_loop(system, nmpc, x[None], args.seconds)
        dx, du = result.x[0, :-1], result.u[0, :-1] - nmpc.u_eq[0]
        costs.append(float((np.einsum("ki,ij,kj->k", dx, q, dx) + 0.1 * du**2).sum() * 0.005))
        us.append(result.u[0])
    stats = nmpc._solver.stats_seen
    iters = np.array([s["iter_count"] for s in stats])
    wall = np.array(nmpc.solve_seconds) * 1e3
    statuses = sorted({s["return_status"] for s in stats})
    print(f"solves {len(stats)}; statuses {statuses}")
    print(f"iterations median {np.median(iters):.0f}, mean {iters.mean():.1f}, max {iters.max()}")
    print(
        f"wall ms per solve median {np.median(wall):.1f}, mean {wall.mean():.1f}, "
        f"p99 {np.percentile(wall, 99):.1f}, max {wall.max():.0f}; total {wall.sum() / 1e3:.1f} s"
    )
    for status in statuses:
        count = sum(s["return_status"] == status for s in stats)
        print(f"  {status}: {count} solves")
    print(f"wall ms per iteration {wall.sum() / max(iters.sum(), 1):.2f}")
    total = sum(s.get("t_wall_total", 0.0) for s in stats)
    for name in TIMERS if total > 0 else ():
        spent = sum(s.get(f"t_wall_{name}", 0.0) for s in stats)
        calls = sum(s.get(f"n_call_{name}", 0) for s in stats)
        print(f"  {name:11s} {100 * spent / total:5.1f} % ({calls} calls)")
    per_start = len(stats) // len(x0)
    for k in range(len(x0)):
        chunk = iters[k * per_start : (k + 1) * per_start]
        print(f"  start {k}: iterations per solve {chunk.tolist()}")
    print(f"realized cost per start {np.round(costs, 4).tolist()}")
    if args.out:
        np.savez(args.out, u=np.array(us), cost=np.array(costs), iters=iters, wall=wall)


if __name__ == "__main__":
    main()
