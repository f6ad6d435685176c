"""The arm's MPC comparison set-up: which joint-speed limits can the true model's first plans
hold? Each of the comparison's 20 seeded starts gets one (cold) nonlinear-MPC solve with
``|dq1| <= L`` per ``L``: IPOPT's status and the planned peak ``|dq1|`` (as
``bench_nmpc.py --first-plans`` does for C3).

The set-up of ``flinn control --system arm --mpc 1.0 --lqr 10 10 1 1 0.1 0.1 --u-limit 12
--x-eq -1.2 0.5 0 0 --x-limit dq1 L``: 20 moves of 50 ms (10 samples of 5 ms),
Q = diag(10, 10, 1, 1), R = 0.1 per input, |tau| <= 12 N m on both joints.

    PYTHONPATH=src python benchmarks/nmpc_arm_first_plans.py 1.5 2 3 inf --json out.json
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch
from bench_nmpc import first_plan_record  # benchmarks/ is on the path of its scripts

from flinn.evaluation.control_benchmark import benchmark_starts
from flinn.evaluation.nmpc import TrueModelNMPC
from flinn.systems import get_system

X_EQ = np.array([-1.2, 0.5, 0.0, 0.0])
MOVES, N = 20, 4  # moves per horizon, states


def first_plans(limits: list[float]) -> dict:
    """Per limit: each start's first solve's status and planned peak ``|dq1|``."""
    system = get_system("arm")
    out = {}
    for limit in limits:
        x_lo, x_hi = np.full(N, -np.inf), np.full(N, np.inf)
        x_lo[2], x_hi[2] = -limit, limit
        nmpc = TrueModelNMPC(
            system, 0.005, 10, MOVES, np.diag([10.0, 10.0, 1.0, 1.0]), np.diag([0.1, 0.1]),
            (-12.0, 12.0), x_lo, x_hi, X_EQ,
        )  # fmt: skip
        out[str(limit)] = first_plan_record(nmpc, benchmark_starts(system, 20, 0), 2, "dq1", limit)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("limits", type=float, nargs="+", metavar="L")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    out = first_plans(args.limits)
    if args.json:
        made = {"command": "python " + " ".join(sys.argv)}
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump({**made, **out}, handle, indent=1)


if __name__ == "__main__":
    main()
