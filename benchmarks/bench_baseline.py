"""Time the analytic baseline (section IV.B) on C3 test trajectories against the old algorithm.

Run: ``python benchmarks/bench_baseline.py [--trajectories 50] [--legacy-trajectories 50]
[--reference]``. Prints numbers; asserts nothing.

"new" is :func:`flinn.evaluation.analytic_prediction.baseline_predict` (fixed-step RK4 split
into an x pass, v at every stage in large batches and a z pass; Newton for ``phi^{-1}`` over
blocks of samples). "legacy" is the algorithm it replaced, rebuilt here from the same module's
pieces: one joint ``[x | z]`` RK4 whose every stage computes v by nested autograd for the
batch, and Newton one sample at a time. ``--reference`` also integrates one trajectory with
the adaptive DOP853 (slow on C3: it collapses at every friction kink) and prints both
methods' error against it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch import Tensor

from flinn.analytic import AnalyticLinearization
from flinn.evaluation.analytic_prediction import _map_back, baseline_predict
from flinn.evaluation.baseline import dataset_input
from flinn.generation import simulate_dataset
from flinn.runtime import set_threads
from flinn.simulate import rk4_step
from flinn.systems import C3


def legacy_predict(system, lin, x0: Tensor, u_fn, times: np.ndarray, substeps: int = 20):
    """The old baseline: joint RK4 with v inside every stage, Newton one sample at a time."""
    n = system.n

    def rhs(t: float, y: Tensor) -> Tensor:
        x, z = y[:, :n], y[:, n:]
        u = u_fn(t)
        return torch.cat([system.dynamics(x, u), z[:, 1:], lin.input_to_v(x, u)[:, None]], dim=1)

    y = torch.cat([x0, lin.phi(x0)], dim=1)
    out = [y]
    for k in range(times.size - 1):
        t0, h = float(times[k]), float(times[k + 1] - times[k]) / substeps
        for s in range(substeps):
            y = rk4_step(rhs, t0 + s * h, y, h)
        out.append(y)
    ys = torch.stack(out, dim=1)
    x_hat, unconverged, _ = _map_back(lin, ys[:, :, n:], x0, block=1)
    return ys[:, :, :n].numpy(), ys[:, :, n:].numpy(), x_hat.numpy(), unconverged


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=50)
    parser.add_argument("--legacy-trajectories", type=int, default=50, help="0: skip legacy")
    parser.add_argument("--reference", action="store_true", help="adaptive DOP853, 1 trajectory")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    threads = set_threads(args.threads)
    print(f"torch {torch.__version__}, threads {threads}")
    data = simulate_dataset(C3(), trajectories=args.trajectories, seed=1)
    u_all, _ = dataset_input(data)
    lin = AnalyticLinearization(C3().uncertain())
    x0 = torch.tensor(data.x[:, 0])
    start = time.perf_counter()
    new = baseline_predict(C3(), lin, x0, u_all, data.times, method="rk4")
    new_s = time.perf_counter() - start
    print(
        f"c3 analytic baseline, {args.trajectories} trajectories x 2 s at 200 Hz, RK4 20 "
        f"substeps, uncertain model: new {new_s:.2f} s (unconverged {new.unconverged})"
    )
    legacy_n = min(args.legacy_trajectories, args.trajectories)
    if legacy_n:
        start = time.perf_counter()
        xs, zs, x_hat, unconverged = legacy_predict(
            C3(), lin, x0[:legacy_n], lambda t: u_all(t)[:legacy_n], data.times
        )
        legacy_s = time.perf_counter() - start
        if legacy_n == args.trajectories:
            ratio = f"{legacy_s / new_s:.1f}x"
        else:  # both costs are per call, nearly independent of the batch size
            ratio = f"{legacy_s / new_s:.1f}x (legacy on {legacy_n} trajectories only)"
        print(
            f"  legacy on {legacy_n}: {legacy_s:.2f} s (unconverged {unconverged}); speed-up "
            f"{ratio}; max |new - legacy|: x_true "
            f"{np.abs(new.x_true[:legacy_n] - xs).max():.1e}, z "
            f"{np.abs(new.z[:legacy_n] - zs).max():.1e}, x_hat "
            f"{np.abs(new.x_hat[:legacy_n] - x_hat).max():.1e} (|x_hat| up to "
            f"{np.abs(x_hat).max():.3g})"
        )
    if args.reference:
        start = time.perf_counter()
        ref = baseline_predict(
            C3(), lin, x0[:1], lambda t: u_all(t)[:1], data.times, method="adaptive"
        )
        ref_s = time.perf_counter() - start
        err_new = np.abs(new.x_hat[:1] - ref.x_hat).max(axis=(0, 1))
        line = (
            f"  adaptive reference (1 trajectory, {ref_s:.1f} s): max |x_hat - x_hat_ref| new "
            f"{np.round(err_new, 4).tolist()}"
        )
        if legacy_n:
            err_legacy = np.abs(x_hat[:1] - ref.x_hat).max(axis=(0, 1))
            line += f", legacy {np.round(err_legacy, 4).tolist()}"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
