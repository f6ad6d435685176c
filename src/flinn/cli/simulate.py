"""``flinn simulate``: simulate a system, or log a plant, under the paper's excitation."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..errors import FlinnError
from .options import (
    add_plant,
    finish_parser,
    nonnegative_float,
    positive_float,
    positive_int,
    seed,
)
from .output import check_out
from .system_choice import load_system

__all__ = ["add_parser", "run"]

#: ``--plant``'s defaults: runs and seconds per run.
PLANT_TRAJECTORIES = 100
PLANT_DURATION = 2.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``simulate`` to the subcommands."""
    p = sub.add_parser(
        "simulate", help="simulate a system, or log a plant, under the paper's excitation"
    )
    add_plant(p, "system name (see `flinn systems`)")
    p.add_argument(
        "--trajectories",
        type=positive_int,
        help=f"default: the paper's count (--plant: {PLANT_TRAJECTORIES})",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        help=f"seconds (default: the paper's; --plant: {PLANT_DURATION:g})",
    )
    p.add_argument(
        "--rate",
        type=positive_float,
        help="sampling rate in Hz (default: the paper's; --plant: the plant's own)",
    )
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
    p.add_argument(
        "--start-fraction",
        type=positive_float,
        metavar="F",
        help="--plant: starts in the middle F of the plant's state box (default 0.5)",
    )
    p.add_argument(
        "--amplitude",
        type=positive_float,
        help="--plant: the excitation's scale, input units (default: half the input "
        "range's half-width)",
    )
    p.add_argument("--out", required=True, help="output file, .npz, .csv or .csv.gz")
    finish_parser(p, run, force=True)


def run(args: argparse.Namespace) -> int:
    """Simulate the dataset and write it to ``--out`` (.npz, .csv or .csv.gz)."""
    out = Path(args.out)
    if not out.name.lower().endswith((".npz", ".csv", ".csv.gz")):
        raise FlinnError(f"--out must end in .npz, .csv or .csv.gz, got {out.name!r}")
    check_out(args, args.out)
    start = time.perf_counter()
    dataset = _plant_logs(args) if args.plant is not None else _simulated(args)
    dataset.save(out)  # .npz, or .csv and .csv.gz by the suffix
    print(f"{dataset.summary()}\nwrote {out} in {time.perf_counter() - start:.1f} s")
    return 0


def _simulated(args: argparse.Namespace):  # noqa: ANN202
    """``--system``: the built-in system simulated with the paper's excitation."""
    from ..generation import simulate_dataset

    for flag, value in (("--start-fraction", args.start_fraction), ("--amplitude", args.amplitude)):
        if value is not None:
            raise FlinnError(f"{flag} is for --plant; --system uses the paper's excitation")
    system = load_system(args.system)
    return simulate_dataset(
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


def _plant_logs(args: argparse.Namespace):  # noqa: ANN202
    """``--plant``: open-loop runs of the plant (:func:`flinn.plants.excitation.multisine_data`)."""
    from ..plants import plant_from_spec
    from ..plants.excitation import multisine_data
    from ..plants.spec import spec_system

    if args.measurement_noise or args.process_noise:
        raise FlinnError("--measurement-noise and --process-noise are for --system, not --plant")
    system = spec_system(args.plant)
    paper = getattr(system, "paper", None)
    rate = args.rate or (paper.rate if paper is not None else None)
    plant = plant_from_spec(
        args.plant, dt=1.0 / rate if rate else None, substeps=args.substeps, seed=args.seed
    )
    fraction = 0.5 if args.start_fraction is None else args.start_fraction
    if fraction > 1:
        raise FlinnError(f"--start-fraction must be at most 1, got {fraction:g}")
    return multisine_data(
        plant,
        args.trajectories or PLANT_TRAJECTORIES,
        args.duration or PLANT_DURATION,
        seed=args.seed,
        start_fraction=fraction,
        amplitude=args.amplitude,
    )
