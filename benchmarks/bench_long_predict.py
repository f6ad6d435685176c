"""Time and peak memory of predicting one long log with FLNet (Algorithm 1, open loop).

Run: ``python benchmarks/bench_long_predict.py [--lengths 2000 8000 60000] [--threads 1]``.
Prints a table; asserts nothing. For each log length it times ``model.predict`` (no grad,
the path ``flinn predict`` / ``evaluate`` take) with the automatic block length and, up to
``--closed-max`` samples, with one block (the closed form, memory quadratic in the length),
in the same run. Every case runs in a fresh process, so that memory freed by an earlier
case cannot hide a later one's; peak memory is that process's resident high-water mark
above its RSS just before the call (``/proc/self/status`` VmHWM after a reset through
``/proc/self/clear_refs``; Linux only, else ``-``).
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from flinn.models import FLNet
from flinn.models.linear import block_length
from flinn.runtime import set_threads

_STATUS = Path("/proc/self/status")
_CLEAR = Path("/proc/self/clear_refs")


def _status_mb(field: str) -> float | None:
    try:
        text = _STATUS.read_text()
    except OSError:
        return None
    found = re.search(rf"{field}:\s+(\d+) kB", text)
    return int(found.group(1)) / 1024 if found else None


def _reset_peak() -> bool:
    try:
        _CLEAR.write_text("5")  # resets VmHWM to the current RSS
    except OSError:
        return False
    return True


def measure(model: FLNet, x: torch.Tensor, u: torch.Tensor, block: int | None, repeats: int):
    """(median seconds, peak MB above the RSS before the first call or None)."""
    peak = None
    times = []
    for r in range(repeats):
        reset = r == 0 and _reset_peak()
        base = _status_mb("VmRSS")
        start = time.perf_counter()
        with torch.no_grad():
            model.predict(x, u, block=block)
        times.append(time.perf_counter() - start)
        if reset and base is not None:
            peak = _status_mb("VmHWM") - base
    return statistics.median(times), peak


def one_case(length: int, block: int | None, repeats: int, dtype: str) -> str:
    """Time and peak memory of one case in this process, as ``"seconds peak_mb base_mb"``."""
    torch.manual_seed(0)
    model = FLNet(2, 1e-3, {"dtype": dtype})
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(1, length + 1, 2, generator=gen)
    u = torch.randn(1, length + 1, generator=gen)
    base = _status_mb("VmRSS")
    seconds, peak = measure(model, x, u, block, repeats)
    return f"{seconds} {_fmt(peak)} {_fmt(base)}"


def run_case(length: int, block: int | None, repeats: int, dtype: str, threads: int):
    """:func:`one_case` in a fresh interpreter: (seconds, peak MB or None, base MB or None)."""
    cmd = [
        sys.executable,
        __file__,
        "--one",
        str(length),
        str(block or 0),
        "--repeats",
        str(repeats),
        "--dtype",
        dtype,
        "--threads",
        str(threads),
    ]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.split()
    seconds, peak, base = out[-3:]
    return float(seconds), None if peak == "-" else float(peak), None if base == "-" else base


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lengths", type=int, nargs="+", default=[2000, 8000, 60000])
    parser.add_argument("--closed-max", type=int, default=8000, help="longest closed-form run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    parser.add_argument("--one", type=int, nargs=2, metavar=("LENGTH", "BLOCK"), help="internal")
    args = parser.parse_args(argv)
    threads = set_threads(args.threads)
    if args.one:
        length, block = args.one
        print(one_case(length, block or None, args.repeats, args.dtype))
        return 0
    print(
        f"torch {torch.__version__}, threads {threads}, C1-like model (n = 2, dt = 1 ms, "
        f"default widths, {args.dtype}), one trajectory, median of {args.repeats}; "
        "each case in a fresh process (peak = VmHWM - VmRSS before the call)"
    )
    print(
        f"{'samples':>8} {'block':>6} {'time s':>8} {'peak MB':>8} {'base MB':>8} "
        f"{'closed s':>9} {'closed MB':>10} {'speed-up':>9}"
    )
    for length in args.lengths:
        fast_s, fast_mb, base = run_case(length, None, args.repeats, args.dtype, threads)
        line = (
            f"{length:8d} {block_length(length):6d} {fast_s:8.3f} {_fmt(fast_mb):>8} "
            f"{base or '-':>8}"
        )
        if length <= args.closed_max:
            closed_s, closed_mb, _ = run_case(length, length, 1, args.dtype, threads)
            line += f" {closed_s:9.3f} {_fmt(closed_mb):>10} {closed_s / fast_s:8.1f}x"
        else:
            line += f" {'-':>9} {'-':>10} {'-':>9}"
        print(line, flush=True)
    return 0


def _fmt(mb: float | None) -> str:
    return "-" if mb is None else f"{mb:.0f}"


if __name__ == "__main__":
    raise SystemExit(main())
