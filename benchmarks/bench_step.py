"""Where a training step's time goes: forward + backward of L1 on a batch of windows.

Run: ``python benchmarks/bench_step.py [--batch 256] [--window 100] [--profile] [--bf16]
[--shooting S]``.
Prints numbers; asserts nothing.

The achieved rate is the step's FLOPs (``torch.utils.flop_counter.FlopCounterMode``) over
its median time; the reference is a matmul of the MLPs' hidden shape ``(batch * m, 64) @
(64, 64)``, repeated to the same FLOPs and timed as one block in the same rounds, so that
both see the same share of a busy machine (a single short matmul dodges the scheduler and
looks faster than anything long can be). ``--profile`` adds torch.profiler's top operators,
``--bf16`` the same step under ``torch.autocast("cpu", torch.bfloat16)`` (speed only: its
accuracy is not measured here), ``--shooting S`` the whole loss (``flinn_loss``) with
``[loss] shooting = S`` against the same loss with the paper's single shot.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

import flinn.models.mlp
from flinn.losses import LossWeights, flinn_loss, trajectory_loss
from flinn.models import FLNet, ModelConfig
from flinn.runtime import set_threads

CASES = [("C1-like", 2, 1e-3), ("C3-like", 4, 5e-3)]


def medians(fns: dict[str, Callable[[], object]], rounds: int) -> dict[str, float]:
    """Median seconds of each function, timed in interleaved rounds (after one warm-up)."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for key, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[key].append(time.perf_counter() - start)
    return {k: statistics.median(v) for k, v in times.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--window", type=int, default=100, help="m, steps per window")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--bf16", action="store_true")
    parser.add_argument("--shooting", type=int, default=0, help="S, steps per short shot")
    args = parser.parse_args(argv)
    threads = set_threads(args.threads)
    batch, m = args.batch, args.window
    print(
        f"torch {torch.__version__}, threads {threads}, batch {batch}, m {m}, default "
        f"ModelConfig (float32), median of {args.rounds} interleaved rounds"
    )
    for label, n, dt in CASES:
        torch.manual_seed(0)
        model = FLNet(n, dt, ModelConfig())
        gen = torch.Generator().manual_seed(1)
        x = torch.randn(batch, m + 1, n, generator=gen)
        u = torch.randn(batch, m + 1, generator=gen)

        def step(model=model, x=x, u=u) -> None:
            model.zero_grad(set_to_none=True)
            trajectory_loss(model.predict(x, u), x[:, 1:]).backward()

        def step_unblocked(step=step) -> None:
            # Every layer on all batch * m rows at once: the MLP before it worked in blocks.
            rows = flinn.models.mlp.CHUNK_ROWS
            flinn.models.mlp.CHUNK_ROWS = 1 << 62
            try:
                step()
            finally:
                flinn.models.mlp.CHUNK_ROWS = rows

        def step_bf16(model=model, x=x, u=u) -> None:
            model.zero_grad(set_to_none=True)
            with torch.autocast("cpu", dtype=torch.bfloat16):
                loss = trajectory_loss(model.predict(x, u), x[:, 1:])
            loss.backward()

        def whole_loss(shooting: int, model=model, x=x, u=u) -> Callable[[], None]:
            weights = LossWeights(shooting=shooting)

            def step() -> None:
                model.zero_grad(set_to_none=True)
                flinn_loss(model, x, u, eps3=10.0, weights=weights).total.backward()

            return step

        z = torch.randn(batch, m, n, generator=gen).requires_grad_()

        def input_to_v(model=model, x=x, u=u) -> None:
            model.zero_grad(set_to_none=True)
            model.input_to_v(x[:, :-1], u[:, :-1]).sum().backward()

        def phi_inverse(model=model, z=z) -> None:
            model.zero_grad(set_to_none=True)
            model.phi_inverse(z).sum().backward()

        with FlopCounterMode(display=False) as counter:
            step()
        flops = counter.get_total_flops()
        a, w = torch.randn(batch * m, 64, generator=gen), torch.randn(64, 64, generator=gen)
        mm_flops = 2 * batch * m * 64 * 64
        reps = max(1, round(flops / mm_flops))

        def matmuls(a=a, w=w, reps=reps) -> None:
            for _ in range(reps):
                a @ w

        fns: dict[str, Callable[[], object]] = {
            "step": step,
            "unblocked": step_unblocked,
            "matmul": matmuls,
            "input_to_v": input_to_v,
            "phi_inverse": phi_inverse,
        }
        if args.bf16:
            fns["bf16"] = step_bf16
        if args.shooting:
            fns["one_shot"], fns["shots"] = whole_loss(0), whole_loss(args.shooting)
        t = medians(fns, args.rounds)
        rate, mm_rate = flops / t["step"] / 1e9, reps * mm_flops / t["matmul"] / 1e9
        print(
            f"{label}: step {1e3 * t['step']:.1f} ms, {flops / 1e9:.3f} GFLOP, "
            f"{rate:.1f} GFLOP/s; same-run matmul ({batch * m} x 64 x 64, x{reps}) "
            f"{mm_rate:.1f} GFLOP/s; step at {100 * rate / mm_rate:.0f}% of it"
        )
        print(
            f"  the same step with MLP layers on all {batch * m} rows at once (before "
            f"CHUNK_ROWS = {flinn.models.mlp.CHUNK_ROWS}): {1e3 * t['unblocked']:.1f} ms, "
            f"{t['unblocked'] / t['step']:.2f}x the blocked step"
        )
        print(
            f"  of the step: alpha/beta (input_to_v) fwd+bwd {1e3 * t['input_to_v']:.1f} ms "
            f"({100 * t['input_to_v'] / t['step']:.0f}%), phi_inverse fwd+bwd "
            f"{1e3 * t['phi_inverse']:.1f} ms ({100 * t['phi_inverse'] / t['step']:.0f}%)"
        )
        if args.bf16:
            print(
                f"  bf16 autocast step {1e3 * t['bf16']:.1f} ms "
                f"({t['step'] / t['bf16']:.2f}x the float32 step)"
            )
        if args.shooting:
            print(
                f"  the whole loss, one shot {1e3 * t['one_shot']:.1f} ms; with shooting = "
                f"{args.shooting} {1e3 * t['shots']:.1f} ms ({t['shots'] / t['one_shot']:.2f}x)"
            )
        if args.profile:
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
                for _ in range(3):
                    step()
            table = prof.key_averages(group_by_input_shape=True).table(
                sort_by="self_cpu_time_total",
                row_limit=12,
                max_name_column_width=24,
                max_shapes_column_width=44,
            )
            print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
