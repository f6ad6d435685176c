"""Latency of one controller call at batch 1 (median, p99) and throughput at batch 1024, for
the Python controller and each export format, default widths, n = 2 and n = 4, one thread;
then a two-input controller (n = 4, indices (2, 2)) for Python, onnxruntime, numpy and C.

The C export is timed twice: "c (ctypes)" calls the compiled library from Python (numpy
arrays in and out, as the other rows), and "c (native)" is a C program that calls
``flinn_controller`` in a loop on changing states, each call timed with CLOCK_MONOTONIC: the
latency a C target sees.

Prints; asserts nothing. Run: ``python benchmarks/bench_export.py``.
"""

from __future__ import annotations

import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from flinn import FLNet  # the network with .controller
from flinn.export import (
    CController,
    NumpyController,
    OnnxController,
    compile_controller,
    export_controller,
)
from flinn.export.c_build import CFLAGS, find_compiler
from flinn.feedback import poles_from_continuous


def _controller(n: int):  # noqa: ANN202
    model = FLNet(n, 1e-3).eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        poles = poles_from_continuous([-3.0 - k for k in range(n)], 1e-3)
        return model.controller(poles=poles, u_limit=10.0)


def _multi_controller():  # noqa: ANN202
    model = FLNet(4, 1e-3, {"inputs": 2, "indices": [2, 2]}).eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        poles = poles_from_continuous([-3.0, -4.0, -5.0, -6.0], 1e-3)
        return model.controller(poles=poles, u_limit=10.0)


def _time(call, reps: int) -> np.ndarray:  # noqa: ANN001
    for _ in range(20):
        call()
    out = np.empty(reps)
    for i in range(reps):
        t = time.perf_counter()
        call()
        out[i] = time.perf_counter() - t
    return out


def _report(name: str, one: np.ndarray, many: np.ndarray) -> None:
    print(
        f"  {name:12s} batch 1: median {np.median(one) * 1e6:8.1f} us, p99 "
        f"{np.percentile(one, 99) * 1e6:8.1f} us;  batch 1024: "
        f"{1024 / np.median(many):12,.0f} states/s"
    )


#: A C program timing ``flinn_controller`` (the exported file is included at CTRL).
HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include CTRL

static double now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}

static int by_value(const void *a, const void *b) {
    double d = *(const double *)a - *(const double *)b;
    return (d > 0) - (d < 0);
}

int main(int argc, char **argv) {
    int reps = argc > 1 ? atoi(argv[1]) : 100000;
    double *ns = malloc(sizeof(double) * reps);
    flinn_real x[FLINN_N], q[FLINN_M] = {0}, u[FLINN_M], q_next[FLINN_M], sink = 0;
    int x_outside[FLINN_N], u_outside[FLINN_M], saturated[FLINN_M];
    for (int r = 0; r < reps; ++r) {
        for (int i = 0; i < FLINN_N; ++i) x[i] = (flinn_real)(0.5 * ((r * 7 + i * 3) % 17) / 17.0);
        double t0 = now_ns();
#if FLINN_M == 1
        flinn_controller(x, q[0], u, q_next, x_outside, u_outside, saturated);
#else
        flinn_controller(x, q, u, q_next, x_outside, u_outside, saturated);
#endif
        ns[r] = now_ns() - t0;
        sink += u[0];
        for (int j = 0; j < FLINN_M; ++j) q[j] = q_next[j] * (flinn_real)0.5;
    }
    qsort(ns, reps, sizeof(double), by_value);
    enum { BATCH = 1024 };
    static flinn_real xb[BATCH * FLINN_N], qb[BATCH * FLINN_M], ub[BATCH * FLINN_M];
    static flinn_real qn[BATCH * FLINN_M];
    static int xo[BATCH * FLINN_N], uo[BATCH * FLINN_M], sb[BATCH * FLINN_M];
    for (int k = 0; k < BATCH * FLINN_N; ++k) xb[k] = (flinn_real)(0.001 * (k % 997));
    double t0 = now_ns();
    for (int r = 0; r < 20; ++r) flinn_controller_batch(BATCH, xb, qb, ub, qn, xo, uo, sb);
    double per_state = (now_ns() - t0) / (20.0 * BATCH);
    printf("%.1f %.1f %.0f %g\n", ns[reps / 2], ns[(int)(0.99 * reps)], 1e9 / per_state,
           (double)(sink + ub[0]));
    return 0;
}
"""


def _native(source: Path, reps: int = 100_000) -> tuple[float, float, float]:
    """``(median us, p99 us, states/s at batch 1024)`` of the compiled C export."""
    harness = source.with_name("harness.c")
    harness.write_text(HARNESS.replace("CTRL", f'"{source.name}"'))
    exe = source.with_name("harness")
    flags = [f for f in CFLAGS if f not in ("-shared", "-fPIC", "-std=c99")]
    subprocess.run([find_compiler(), *flags, "-o", str(exe), str(harness), "-lm"], check=True)
    out = subprocess.run([str(exe), str(reps)], capture_output=True, text=True, check=True)
    median, p99, rate, _ = (float(v) for v in out.stdout.split())
    return median / 1e3, p99 / 1e3, rate


def _report_c(ctrl, tmp: str, x1, q1, x_many, q_many, reps: int) -> None:  # noqa: ANN001
    source = export_controller(ctrl, "c", Path(tmp) / "c.c")
    lib = CController(compile_controller(source))
    _report(
        "c (ctypes)",
        _time(lambda: lib.step(x1, q1), reps),
        _time(lambda: lib.step(x_many, q_many), 50),
    )
    median, p99, rate = _native(source)
    print(
        f"  {'c (native)':12s} batch 1: median {median:8.2f} us, p99 {p99:8.2f} us;  "
        f"batch 1024: {rate:12,.0f} states/s"
    )


def _report_files(ctrl, tmp: str, x1, q1, x_many, q_many, reps: int) -> None:  # noqa: ANN001
    """The onnxruntime, numpy and C rows for one controller."""
    session = OnnxController(export_controller(ctrl, "onnx", Path(tmp) / "c.onnx")).session
    feed1 = {"x": x1.astype(np.float32), "q": q1.astype(np.float32)}
    feedm = {"x": x_many.astype(np.float32), "q": q_many.astype(np.float32)}
    _report(
        "onnxruntime",
        _time(lambda: session.run(None, feed1), reps),
        _time(lambda: session.run(None, feedm), 50),
    )
    npc = NumpyController.load(export_controller(ctrl, "numpy", Path(tmp) / "c.npz"))
    _report(
        "numpy",
        _time(lambda: npc.step(x1, q1), reps),
        _time(lambda: npc.step(x_many, q_many), 50),
    )
    _report_c(ctrl, tmp, x1, q1, x_many, q_many, reps)


def bench(n: int, reps: int = 2000) -> None:
    torch.set_num_threads(1)
    ctrl = _controller(n)
    x1, x_many = np.zeros((1, n)), np.random.default_rng(0).normal(size=(1024, n))
    q1, q_many = np.zeros(1), np.zeros(1024)
    print(f"n = {n} (default widths 64x64, one coupling block)")
    ctrl.reset(1)
    one = _time(lambda: ctrl(x1), reps)
    ctrl.reset(1024)
    many = _time(lambda: ctrl(x_many), 50)
    _report("python", one, many)
    with tempfile.TemporaryDirectory() as tmp:
        ts = torch.jit.load(str(export_controller(ctrl, "torchscript", Path(tmp) / "c.pt")))
        t1, tq1 = torch.zeros(1, n), torch.zeros(1)
        tm, tqm = torch.as_tensor(x_many, dtype=torch.float32), torch.zeros(1024)
        with torch.no_grad():
            _report("torchscript", _time(lambda: ts(t1, tq1), reps), _time(lambda: ts(tm, tqm), 50))
        _report_files(ctrl, tmp, x1, q1, x_many, q_many, reps)


def bench_multi(reps: int = 2000) -> None:
    """The m = 2 controller: ``x (B, 4)``, ``q (B, 2)`` -> ``u (B, 2)``."""
    torch.set_num_threads(1)
    ctrl, n, m = _multi_controller(), 4, 2
    x1, x_many = np.zeros((1, n)), np.random.default_rng(0).normal(size=(1024, n))
    q1, q_many = np.zeros((1, m)), np.zeros((1024, m))
    print(f"n = {n}, m = {m} inputs, indices (2, 2) (default widths 64x64, one coupling block)")
    ctrl.reset(1)
    one = _time(lambda: ctrl(x1), reps)
    ctrl.reset(1024)
    _report("python", one, _time(lambda: ctrl(x_many), 50))
    with tempfile.TemporaryDirectory() as tmp:
        _report_files(ctrl, tmp, x1, q1, x_many, q_many, reps)


if __name__ == "__main__":
    warnings.simplefilter("ignore", DeprecationWarning)
    for n in (2, 4):
        bench(n)
    bench_multi()
