"""``flinn simulate``: simulate a system with the paper's excitation."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..errors import FlinnError
from .options import finish_parser, nonnegative_float, positive_float, positive_int, seed
from .output import check_out
from .system_choice import load_system

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``simulate`` to the subcommands."""
    p = sub.add_parser("simulate", help="simulate a system with the paper's excitation")
    p.add_argument("--system", required=True, help="system name (see `flinn systems`)")
    p.add_argument("--trajectories", type=positive_int, help="default: the paper's count")
    p.add_argument("--duration", type=positive_float, help="seconds (default: the paper's)")
    p.add_argument("--rate", type=positive_float, help="sampling rate in Hz (default: paper's)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--substeps", type=positive_int, default=10, help="RK4 steps per sample")
    for kind, per in (("measurement", ""), ("process", " per sample")):
        p.add_argument(
            f"--{kind}-noise",
            type=nonnegative_float,
            default=0.0,
            metavar="VAR",
            help=f"variance of Gaussian {kind} noise{per}",
        )
    p.add_argument("--out", required=True, help="output file, .npz or .csv")
    finish_parser(p, run, force=True)


def run(args: argparse.Namespace) -> int:
    """Simulate the dataset and write it to ``--out`` (.npz, .csv or .csv.gz)."""
    from ..generation import simulate_dataset

    system = load_system(args.system)
    out = Path(args.out)
    if not out.name.lower().endswith((".npz", ".csv", ".csv.gz")):
        raise FlinnError(f"--out must end in .npz, .csv or .csv.gz, got {out.name!r}")
    check_out(args, args.out)
    start = time.perf_counter()
    dataset = simulate_dataset(
        system,
        trajectories=args.trajectories,
        duration=args.duration,
        rate=args.rate,
        seed=args.seed,
        substeps=args.substeps,
        measurement_noise_var=args.measurement_noise,
        process_noise_var=args.process_noise,
        progress=True,
    )
    if out.suffix == ".csv":
        dataset.to_csv(out)
    else:
        dataset.save(out)
    print(f"{dataset.summary()}\nwrote {out} in {time.perf_counter() - start:.1f} s")
    return 0
