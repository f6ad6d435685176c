"""Why the learned MPC overshoots C3's speed limit, and what holding the move changes.

The comparison's C3 set-up (``flinn control --system c3 --mpc 1.0 --lqr 10 1 10 1 0.1
--u-limit 5 --x-limit x4 10``: 20 moves of 50 ms, |u| <= 5, |x4| <= 10) on the learned MPC
alone, for ``hold="u"`` (the default: the input of the solve's sample is held for the move)
and ``hold="v"`` (the move ``v`` is held, ``u = sat(alpha(x) + beta(x) v)`` every sample, as
the prediction assumes). Writes ``--json``:

* ``first_solve``: the start that leaves the limit with ``hold="u"``, its first plan's x4 at
  the first move ends three ways: the QP's linearised prediction, the model's own exact
  rollout of the plan (``z`` propagated linearly, ``x = phi^-1(z)``), and the true C3 driven
  open loop by the plan held as ``v`` and as ``u``;
* ``closed_loop[hold]``: the largest |x4| over the limit, fallback samples, the error of the
  predicted x4 at the end of each solve's first move against the plant (median, p99, max over
  the 20 x 100 solves), and the largest |x4| inside a move beyond its value at the move's
  ends (the limit is imposed at the move ends only);
* ``c1``: the learned MPC's mean realized cost on C1 (|u| <= 2, no state limit) both ways.

``--arm RUN`` instead: the learned MPC alone on the arm's comparison (``flinn control
--system arm --mpc 1.0 --lqr 10 10 1 1 0.1 0.1 --u-limit 12 --x-eq -1.2 0.5 0 0 --x-limit
dq1 L``, ``L`` from ``--arm-limit``) both ways: its summary (cost, violations, settled) per
hold.

    PYTHONPATH=src python benchmarks/mpc_hold_probe.py --c3 RUN --c1 RUN --json out.json
    PYTHONPATH=src python benchmarks/mpc_hold_probe.py --arm RUN --json arm.json
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np
import torch

from flinn.evaluation import mpc_comparison as mc
from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.evaluation.control_benchmark import benchmark_starts
from flinn.feedback.mpc import MPCController
from flinn.systems import get_system
from flinn.training import load_run

torch.set_num_threads(1)
Q3, R, LIMIT, PERIOD = np.diag([10.0, 1.0, 10.0, 1.0]), 0.1, 10.0, 10  # PERIOD: samples


def _mpc(model: Any, hold: str) -> MPCController:
    return MPCController(
        model, 1.0, Q3, R, 5.0, x_limits={3: LIMIT}, x_eq=np.zeros(4), period=0.05, hold=hold
    )


class _Recorder:
    """The MPC as the loop sees it, keeping each solve's predicted states and fallbacks."""

    def __init__(self, mpc: MPCController) -> None:
        self.mpc, self.dt, self.k = mpc, mpc.dt, 0
        self.plans: list[tuple[int, np.ndarray]] = []
        self.fallback: list[np.ndarray] = []

    @property
    def last_flags(self) -> Any:
        return self.mpc.last_flags

    def reset(self, batch: int) -> None:
        self.mpc.reset(batch)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        u = self.mpc(x)
        if self.mpc.last_step.solved:
            self.plans.append((self.k, self.mpc.predicted_states.copy()))
        self.fallback.append(self.mpc.last_step.fallback.copy())
        self.k += 1
        return u


def closed_loop(model: Any, system: Any, x0: np.ndarray, hold: str) -> dict[str, Any]:
    """The 20 starts for 5 s with ``hold``: violation, fallbacks, first-move errors."""
    rec = _Recorder(_mpc(model, hold))
    x4 = simulate_closed_loop(system, rec, x0, 5.0, on_blowup="mark").x[:, :, 3]
    errors = []
    for k, plan in rec.plans:
        if k + PERIOD < x4.shape[1]:
            e = np.abs(x4[:, k + PERIOD] - plan[:, 0, 3])
            errors.append(e[np.isfinite(e)])
    errors = np.concatenate(errors)
    inside = 0.0  # |x4| inside a move beyond the larger of its two ends
    for j in range((x4.shape[1] - 1) // PERIOD):
        seg = np.abs(x4[:, j * PERIOD : (j + 1) * PERIOD + 1])
        inside = max(inside, float(np.nanmax(seg.max(axis=1) - seg[:, [0, -1]].max(axis=1))))
    over = np.maximum(np.abs(x4) - LIMIT, 0.0).max(axis=1)
    return {
        "x4_over_limit_max": float(over.max()),
        "starts_over_limit": np.flatnonzero(over > 0).tolist(),
        "x4_abs_max": float(np.abs(x4).max()),
        "fallback_samples": int(np.sum(rec.fallback)),
        "first_move_x4_error": {
            "median": float(np.median(errors)),
            "p99": float(np.percentile(errors, 99)),
            "max": float(errors.max()),
        },
        "inside_move_over_ends_max": inside,
    }


def first_solve(model: Any, system: Any, x0: np.ndarray, moves: int = 2) -> dict[str, Any]:
    """The first plan from ``x0`` ``(n,)``: x4 at the first ``moves`` move ends, four ways."""
    mpc = _mpc(model, "u")
    u0 = mpc(x0[None])
    core = mpc.core
    plan = np.concatenate([core._v_hold[:, None], core._guess[:, :-1]], axis=1)[0]  # (N, m)
    z = mpc.maps.phi(x0[None])[0]
    rollout = []
    for k in range(moves):
        z = core._ap @ z + core._bp @ plan[k] + core._g @ core._affine()[0]
        rollout.append(z)
    model_x4 = mpc.maps.phi_inverse(np.array(rollout))[:, 3]

    class _Open:
        """The plan open loop: v held (u every sample) or u held (set at each move start)."""

        def __init__(self, hold: str) -> None:
            self.hold, self.dt, self.k, self.last_flags = hold, mpc.dt, 0, None

        def reset(self, batch: int) -> None:
            self.k = 0

        def __call__(self, x: np.ndarray) -> np.ndarray:
            if self.hold == "v" or self.k % PERIOD == 0:
                a, b = mpc.maps.alpha_beta(np.asarray(x))
                v = plan[min(self.k // PERIOD, len(plan) - 1), 0]
                self.u = np.clip(a[:, 0] + b[:, 0, 0] * v, -5.0, 5.0)
            self.k += 1
            return self.u

    seconds = moves * PERIOD * mpc.dt
    ends = [PERIOD * (k + 1) for k in range(moves)]
    truth = {
        hold: simulate_closed_loop(system, _Open(hold), x0[None], seconds).x[0, ends, 3].tolist()
        for hold in ("v", "u")
    }
    return {
        "x0": x0.tolist(),
        "first_input": float(u0[0]),
        "qp_linearised": mpc.predicted_states[0, :moves, 3].tolist(),
        "model_rollout": model_x4.tolist(),
        "plant_v_held": truth["v"],
        "plant_u_held": truth["u"],
    }


def c1_costs(run: str) -> dict[str, float]:
    """The learned MPC's mean realized cost on C1's 20 starts (|u| <= 2, 5 s) per hold."""
    model = load_run(run).model.eval()
    out = {}
    for hold in ("u", "v"):
        cfg = mc.ComparisonConfig(
            Q=np.diag([10.0, 1.0]), R=R, u_limit=2.0, nonlinear=False, mpc_hold=hold
        )
        out[hold] = float(np.mean(mc.compare_mpc(model, get_system("c1"), cfg).reports["mpc"].cost))
    return out


def arm_summaries(run: str, limit: float) -> dict[str, Any]:
    """The learned MPC's summary on the arm's comparison with ``|dq1| <= limit`` (no other
    controller) per hold."""
    model = load_run(run).model.eval()
    out = {}
    for hold in ("u", "v"):
        cfg = mc.ComparisonConfig(
            Q=np.diag([10.0, 10.0, 1.0, 1.0]),
            R=R,
            u_limit=12.0,
            x_limits={2: limit},
            x_eq=(-1.2, 0.5, 0.0, 0.0),
            nonlinear=False,
            mpc_hold=hold,
        )
        out[hold] = mc.compare_mpc(model, get_system("arm"), cfg).to_dict()["mpc"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--c3", help="the C3 run folder (control recipe)")
    parser.add_argument("--c1", help="the C1 run folder (control recipe)")
    parser.add_argument("--arm", help="instead: the arm's run folder")
    parser.add_argument("--arm-limit", type=float, default=1.5, help="the arm's |dq1| limit")
    parser.add_argument("--json", required=True)
    args = parser.parse_args()
    if args.arm:
        out = {
            "command": f"python benchmarks/mpc_hold_probe.py --arm {args.arm} "
            f"--arm-limit {args.arm_limit:g} --json {args.json}",
            "arm_mpc": arm_summaries(args.arm, args.arm_limit),
        }
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=2)
        print(json.dumps(out, indent=2))
        return
    if not (args.c3 and args.c1):
        parser.error("give --c3 and --c1 (or --arm)")
    model = load_run(args.c3).model.eval()
    system = get_system("c3")
    x0 = benchmark_starts(system, 20, 0)
    loops = {hold: closed_loop(model, system, x0, hold) for hold in ("u", "v")}
    worst = loops["u"]["starts_over_limit"]
    out = {
        "command": f"python benchmarks/mpc_hold_probe.py --c3 {args.c3} --c1 {args.c1} "
        f"--json {args.json}",
        "closed_loop": loops,
        "first_solve": {"start": worst[0], **first_solve(model, system, x0[worst[0]])}
        if worst
        else None,
        "c1_cost_mean": c1_costs(args.c1),
    }
    with open(args.json, "w", encoding="utf-8") as f:
        json.dump(out, f, indent=2)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
