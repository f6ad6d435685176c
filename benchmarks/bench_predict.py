"""Training-step time of FLNet's closed-form window prediction vs a per-step loop.

Run: ``python benchmarks/bench_predict.py [--device cpu|cuda|auto] [--threads 1]``.
Prints a table; asserts nothing. One "step" is forward + backward of L1 on a batch of
windows, what a trainer does per optimiser step.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from functools import partial

import torch

from flinn.losses import trajectory_loss
from flinn.models import FLNet, ModelConfig
from flinn.runtime import resolve_device, set_threads

CASES = [("C1-like", 2, 1e-3), ("C3-like", 4, 5e-3)]
WINDOWS = (10, 50, 200)


def predict_loop(model: FLNet, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Algorithm 1 as printed, one time step per iteration (the reference)."""
    a, b = model.A, model.B
    z, out = model.phi(x[:, 0]), []
    for k in range(x.shape[1] - 1):
        z = z @ a.T + model.input_to_v(x[:, k], u[:, k])[:, None] * b[:, 0]
        out.append(model.phi_inverse(z))
    return torch.stack(out, dim=1)


def time_step(
    model: FLNet,
    predict: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    x: torch.Tensor,
    u: torch.Tensor,
    repeats: int,
) -> float:
    """Median seconds of one forward + backward of L1."""

    def step() -> None:
        model.zero_grad(set_to_none=True)
        trajectory_loss(predict(x, u), x[:, 1:]).backward()

    def sync() -> None:
        if x.device.type == "cuda":
            torch.cuda.synchronize()

    step()  # warm-up (allocator, kernels)
    sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        sync()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--windows", type=int, nargs="+", default=list(WINDOWS))
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    args = parser.parse_args(argv)

    threads = set_threads(args.threads)
    device = resolve_device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    print(f"torch {torch.__version__}, device {device} ({name}), threads {threads}")
    print(
        f"batch {args.batch}, dtype {args.dtype}, default ModelConfig widths, median of "
        f"{args.repeats}"
    )
    print(f"{'system':8} {'m':>4} {'fast ms':>9} {'loop ms':>9} {'speed-up':>9} {'samples/s':>12}")
    for label, n, dt in CASES:
        torch.manual_seed(0)
        model = FLNet(n, dt, ModelConfig(dtype=args.dtype)).to(device)
        gen = torch.Generator().manual_seed(1)
        for m in args.windows:
            x = torch.randn(args.batch, m + 1, n, generator=gen).to(device, model.A.dtype)
            u = torch.randn(args.batch, m + 1, generator=gen).to(device, model.A.dtype)
            fast = time_step(model, model.predict, x, u, args.repeats)
            loop = time_step(model, partial(predict_loop, model), x, u, args.repeats)
            rate = args.batch * m / fast  # predicted states per second of training
            print(
                f"{label:8} {m:4d} {1e3 * fast:9.2f} {1e3 * loop:9.2f} {loop / fast:8.1f}x "
                f"{rate:12,.0f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
