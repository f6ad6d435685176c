"""Time SINDYc's fit on C3-like data: flinn's stacked, compressed fit against pysindy's own.

Run: ``python benchmarks/bench_peers.py [--trajectories 300] [--threads 1]``. Prints
numbers; asserts nothing. Needs pysindy (``pip install flinn[peers]``).

"pysindy" is ``ps.SINDy(...).fit`` on the list of trajectories with plain ``ps.STLSQ``, as a
pysindy user writes it. "flinn" is :class:`flinn.evaluation.peers.SINDYc`'s fit: the
trajectories stacked into one array, STLSQ on the triangular factor
(:mod:`flinn.evaluation.peers.stlsq`). Both use the same library and hyper-parameters, so
their coefficients must agree; the largest difference is printed beside the times.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from flinn.data import Dataset
from flinn.evaluation.peers import DiscreteSINDYc, SINDYc
from flinn.evaluation.peers.sindyc import _library, require_pysindy
from flinn.generation import simulate_dataset
from flinn.runtime import set_threads
from flinn.systems import C3

#: A small and the largest library of SINDYc's default grid.
SETTINGS = (
    {"degree": 2, "fourier": 0, "products": False, "threshold": 0.01},
    {"degree": 4, "fourier": 1, "products": True, "threshold": 0.01},
)


def pysindy_fit(ps, data: Dataset, hp: dict, discrete: bool) -> tuple[float, np.ndarray]:
    """Seconds and coefficients of pysindy's own multi-trajectory fit."""
    library = _library(ps, data.n, hp["degree"], hp["fourier"], hp["products"], data.m)
    optimizer, dt = ps.STLSQ(threshold=hp["threshold"], alpha=1e-6), data.dt
    xs = [np.array(t.x) for t in data]
    us = [np.array(t.u).reshape(len(t.u), -1) for t in data]
    start = time.perf_counter()
    if discrete:
        model = ps.DiscreteSINDy(optimizer=optimizer, feature_library=library)
        increments = [(x[1:] - x[:-1]) / dt for x in xs]
        model.fit([x[:-1] for x in xs], t=dt, x_next=increments, u=[u[:-1] for u in us])
    else:
        model = ps.SINDy(optimizer=optimizer, feature_library=library)
        model.fit(xs, t=dt, u=us)
    return time.perf_counter() - start, np.asarray(model.coefficients())


def flinn_fit(data: Dataset, hp: dict, discrete: bool) -> tuple[float, np.ndarray]:
    """Seconds and coefficients of flinn's SINDYc fit (one setting, no search)."""
    peer = (DiscreteSINDYc if discrete else SINDYc)(grid=[hp])
    start = time.perf_counter()
    peer._fit(data, hp)
    return time.perf_counter() - start, peer.coefficients


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    ps = require_pysindy()
    threads = set_threads(args.threads)
    system = C3()
    paper = system.paper
    data = simulate_dataset(
        system, args.trajectories, duration=paper.duration, rate=paper.rate, seed=1
    )
    print(
        f"pysindy {ps.__version__}, threads {threads}, "
        f"C3: {data.num_trajectories} trajectories, {data.num_samples} samples"
    )
    print("| model | library | pysindy fit | flinn fit | ratio | max coefficient difference |")
    print("|---|---|---|---|---|---|")
    warnings.simplefilter("ignore", UserWarning)
    for discrete in (False, True):
        for hp in SETTINGS:
            theirs_s, theirs = pysindy_fit(ps, data, hp, discrete)
            ours_s, ours = flinn_fit(data, hp, discrete)
            diff = np.abs(ours - theirs).max() / max(np.abs(theirs).max(), 1e-300)
            name = "sindyc-discrete" if discrete else "sindyc"
            library = f"degree {hp['degree']}" + (", Fourier products" if hp["products"] else "")
            print(
                f"| {name} | {library} | {theirs_s:.2f} s | {ours_s:.2f} s | "
                f"{theirs_s / ours_s:.1f}x | {diff:.1e} (relative) |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
