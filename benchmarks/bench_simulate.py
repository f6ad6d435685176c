"""Time RK4 data generation: the paper's C1 and C2 training sets (against a
one-trajectory-at-a-time SciPy loop) and one long C1 run (the scalar path against the batched
torch path, same run). Prints numbers; asserts nothing.

    python benchmarks/bench_simulate.py [--quick] [--threads N] [--long-duration 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import flinn.simulate
from flinn.generation import simulate_experiment
from flinn.runtime import set_threads
from flinn.signals import MultiSine
from flinn.simulate import rk4, simulate, solve_reference
from flinn.systems import C1, C2


def bench_system(system, trajectories: int, reference_count: int, rtol: float) -> None:
    paper = system.paper
    steps = round(paper.duration * paper.rate)
    start = time.perf_counter()
    exp = simulate_experiment(system, trajectories, paper.duration, paper.rate, seed=0)
    sim, signal = exp.simulation, exp.signal
    batch_s = time.perf_counter() - start
    per_batch = batch_s / trajectories
    print(
        f"{system.name}: simulate_experiment {trajectories} x {paper.duration:g} s "
        f"at {paper.rate:g} Hz "
        f"({trajectories * (steps + 1):,} samples, substeps 10): {batch_s:.2f} s, "
        f"{trajectories / batch_s:,.0f} trajectories/s"
    )

    count = min(reference_count, trajectories)
    x0 = torch.from_numpy(sim.x_true[:count, 0])
    sub = MultiSine.sample(count, signal.duration, signal.config, seed=signal.seed)
    start = time.perf_counter()
    ref = solve_reference(system, x0, sub, sim.times, rtol=rtol, atol=1e-10)
    ref_s = time.perf_counter() - start
    per_ref = ref_s / count
    # A smaller count re-draws different inputs than the batch's first `count`, so the
    # accuracy check integrates the same subset with RK4 again.
    err = np.abs(rk4(system, x0, sub, 1.0 / paper.rate, steps).numpy() - ref).max()
    print(
        f"{system.name}: solve_ivp DOP853 rtol {rtol:g}, one at a time, {count} trajectories: "
        f"{ref_s:.2f} s, {count / ref_s:,.1f} trajectories/s; per-trajectory speed ratio "
        f"(reference time / batch time) {per_ref / per_batch:,.3g}x; "
        f"max |RK4 - reference| = {err:.2e}"
    )


def bench_long(duration: float, torch_duration: float) -> None:
    """One C1 trajectory of ``duration`` s at 1 kHz; the torch path on ``torch_duration`` s."""
    start = time.perf_counter()
    exp = simulate_experiment(C1(), 1, duration, 1000.0, seed=1)
    scalar_s = time.perf_counter() - start
    # The same signal and initial state through the batched torch path (the only path
    # before the scalar one), over the first torch_duration seconds.
    steps = round(torch_duration * 1000.0)
    x0 = torch.from_numpy(exp.simulation.x_true[:, 0])
    limit = flinn.simulate.SCALAR_MAX_BATCH
    flinn.simulate.SCALAR_MAX_BATCH = 0
    try:
        start = time.perf_counter()
        ref = simulate(C1(), x0, exp.signal, 1e-3, steps)
        torch_s = time.perf_counter() - start
    finally:
        flinn.simulate.SCALAR_MAX_BATCH = limit
    diff = np.abs(exp.simulation.x_true[:, : steps + 1] - ref.x_true).max()
    per_scalar, per_torch = scalar_s / duration, torch_s / torch_duration
    print(
        f"c1: one {duration:g} s trajectory at 1 kHz (substeps 10): {scalar_s:.2f} s "
        f"({per_scalar:.3f} s per simulated s, scalar path); batched torch path on "
        f"{torch_duration:g} s: {torch_s:.2f} s ({per_torch:.3f} s/s), ratio "
        f"{per_torch / per_scalar:.1f}x; max |scalar - torch| over the common "
        f"{torch_duration:g} s = {diff:.1e}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of C2, fewer references")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--long-duration", type=float, default=60.0, help="seconds")
    args = parser.parse_args(argv)
    threads = set_threads(args.threads)
    print(f"torch {torch.__version__}, intra-op threads: {threads}")
    bench_long(args.long_duration, min(5.0, args.long_duration))
    c2_count = 350 if args.quick else C2.paper.trajectories
    reference_count = 5 if args.quick else 20
    bench_system(C2(), c2_count, reference_count, rtol=1e-8)
    bench_system(C1(), C1.paper.trajectories, reference_count, rtol=1e-8)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
