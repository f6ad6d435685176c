"""QP solve time per move of the MPC (20 moves, n = 4), for each solver of flinn[mpc].

A hand-built exact model (phi = identity, alpha = 0, beta = 1) of the 4-state chain at
dt = 0.01 s, |u| <= 1 (tight: the LQR law would saturate) and optionally |x4| <= 0.5;
20 seeded starts, 20 moves each in closed loop. The QP is the same for a learned model of
the same size (dense, 20 variables); only the model evaluations around it differ.

    PYTHONPATH=src python benchmarks/bench_mpc_solvers.py
"""

from __future__ import annotations

import itertools
import time

import numpy as np
import torch

from flinn.feedback.mpc import MPCController
from flinn.models import FLNet, ModelConfig, brunovsky_zoh

torch.set_num_threads(1)
N_STATES, DT = 4, 0.01


def identity_flnet(n: int, dt: float) -> FLNet:
    config = ModelConfig(dtype="float64", alpha_hidden=(), beta_hidden=(), coupling_hidden=(8,))
    model = FLNet(n, dt, config)
    with torch.no_grad():
        for net in model.inn.blocks[0].nets:
            net.net[-1].weight.zero_()
            net.net[-1].bias.zero_()
        model.alpha_net.net[-1].weight.zero_()
        model.alpha_net.net[-1].bias.zero_()
        model.beta_net.net[-1].weight.zero_()
        model.beta_net.net[-1].bias.fill_(1.0)
    return model


def run(
    solver: str, x_limits: dict | None, starts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    model = identity_flnet(N_STATES, DT)
    a, b = brunovsky_zoh(N_STATES, DT)
    q = np.diag([100.0, 10.0, 1.0, 0.1])
    mpc = MPCController(model, 20 * DT, q, 0.01, u_limits=1.0, x_limits=x_limits, solver=solver)
    seconds, cpu, fallbacks = [], [], 0
    x = starts.copy()
    mpc.reset(len(x))
    for _ in range(20):
        u = mpc(x)
        seconds.extend(mpc.last_step.solve_seconds.tolist())
        cpu.extend(mpc.last_step.solve_cpu_seconds.tolist())
        fallbacks += int(mpc.last_flags.fallback.sum())
        x = x @ a.T + np.outer(u, b[:, 0])
    return np.array(seconds), np.array(cpu), fallbacks


def main() -> None:
    rng = np.random.default_rng(0)
    starts = rng.uniform(-1.0, 1.0, size=(20, N_STATES)) * np.array([1.0, 0.5, 0.2, 0.2])
    print(
        f"{'solver':10s} {'limits':8s} {'wall median/p99 ms':>19s} "
        f"{'cpu median/p99 ms':>18s} fallbacks"
    )
    for limits_name, limits in (("u", None), ("u + x4", {3: 0.5})):
        for solver in ("daqp", "osqp", "proxsuite"):
            run(solver, limits, starts[:2])  # warm the imports
            wall, cpu, fb = run(solver, limits, starts)
            w, c = wall * 1e3, cpu * 1e3
            print(
                f"{solver:10s} {limits_name:8s} {np.median(w):9.3f} / {np.percentile(w, 99):7.3f} "
                f"{np.median(c):8.3f} / {np.percentile(c, 99):7.3f} {fb}"
            )


def whole_step(samples: int = 40) -> None:
    """The whole controller call for one loop on a default-size learned n = 4 model
    (untrained: the same networks, so the same cost): the model maps, the QP and its solve."""
    torch.manual_seed(0)
    model = FLNet(N_STATES, DT, ModelConfig(dtype="float64"))
    gen = torch.Generator().manual_seed(0)
    model.from_data_statistics(
        torch.rand(500, N_STATES, generator=gen, dtype=torch.float64) * 2 - 1,
        torch.rand(500, generator=gen, dtype=torch.float64) * 2 - 1,
    )
    for numpy_maps, input_model in itertools.product((False, True), ("frozen", "tangent")):
        mpc = MPCController(
            model, 20 * DT, np.eye(N_STATES), 0.1, u_limits=0.5, period=DT, input_model=input_model
        )
        ctrl: object = mpc
        if numpy_maps:
            import tempfile
            from pathlib import Path

            from flinn.export.numpy_mpc import NumpyMPCController, export_mpc_numpy

            path = export_mpc_numpy(mpc, Path(tempfile.mkdtemp()) / "mpc.npz")
            ctrl = NumpyMPCController.load(path)
        x = np.full((1, N_STATES), 0.3)
        wall, cpu = [], []
        for _ in range(samples):
            w, c = time.perf_counter(), time.thread_time()
            ctrl(x)  # type: ignore[operator]
            wall.append(time.perf_counter() - w)
            cpu.append(time.thread_time() - c)
            x = 0.97 * x
        w, c = np.array(wall[2:]) * 1e3, np.array(cpu[2:]) * 1e3
        name = ("numpy runtime" if numpy_maps else "torch controller") + f", {input_model}"
        print(
            f"whole step, {name:25s} (1 loop, 20 moves, n = 4): wall median/p99 "
            f"{np.median(w):.2f}/{np.percentile(w, 99):.2f} ms, cpu "
            f"{np.median(c):.2f}/{np.percentile(c, 99):.2f} ms"
        )


if __name__ == "__main__":
    start = time.perf_counter()
    main()
    whole_step()
    print(f"({time.perf_counter() - start:.1f} s)")
