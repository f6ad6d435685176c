"""``flinn collect``: log the model's own controller with dither on a plant (for ``--init``)."""

from __future__ import annotations

import argparse

from .design import stable_poles
from .options import (
    add_model,
    add_plant,
    add_poles,
    finish_parser,
    positive_float,
    positive_int,
    seed,
)
from .output import check_out
from .system_choice import load_plant
from .train_control import say_which_model

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``collect`` to the subcommands."""
    p = sub.add_parser(
        "collect", help="log the model's own controller with dither on a plant (for --init)"
    )
    add_model(p)
    add_plant(p, "the plant (a built-in system) to run")
    p.add_argument("--out", required=True, help="closed-loop logs, .npz or .csv")
    p.add_argument(
        "--targets",
        type=float,  # NaN and inf are refused by identification_data, in its words
        nargs="+",
        required=True,
        metavar="X1",
        help="values of the first output (x1; an arm: q1) to regulate to, in turn (the other "
        "states at the equilibrium: a built-in system's, else the model's steady state)",
    )
    p.add_argument("--runs", type=positive_int, default=40, help="loops in all (40)")
    p.add_argument("--duration", type=positive_float, default=2.0, help="seconds per loop (2)")
    p.add_argument(
        "--dither-rms", type=positive_float, default=1.0, help="dither rms, input units (1)"
    )
    add_poles(p)
    p.add_argument("--seed", type=seed, default=0, help="seed of the starts and the dither")
    p.add_argument(
        "--start-fraction",
        type=positive_float,
        default=0.25,
        help="loops start within this fraction of the box around each target (0.25)",
    )
    finish_parser(p, run, force=True)


def run(args: argparse.Namespace) -> int:
    """Run the closed loops with dither and write their logs to ``--out``."""
    from ..evaluation.identification import identification_data
    from ..training import load_run

    check_out(args, args.out, "--out", {"the model": args.model})
    model = load_run(args.model).model
    model.eval()
    say_which_model(model, args.model)
    system = load_plant(args, model)
    note = _dither_note(model, args.dither_rms)
    if note:
        print(note)
    data = identification_data(
        model,
        system,
        args.targets,
        runs=args.runs,
        duration=args.duration,
        dither_rms=args.dither_rms,
        poles=None if args.poles is None else stable_poles(args.poles),
        seed=args.seed,
        start_fraction=args.start_fraction,
    )
    data.save(args.out)  # .npz, or .csv and .csv.gz by the suffix
    print(f"wrote {args.out}: {data.num_trajectories} closed-loop runs")
    print(f"fine-tune with: flinn train --init {args.model} --data {args.out}")
    return 0


def _dither_note(model, rms: float) -> str | None:  # noqa: ANN001
    """A note when the dither's rms is over half the narrowest training input half-range:
    the loops, saturated to that range, would log the clip rather than the plant's response
    (the default rms, 1, suits the built-in systems' inputs, not a plant's of +-0.1)."""
    import numpy as np

    from ..feedback import TrustRegion

    region = TrustRegion.of_model(model)
    half = (np.asarray(region.u_max, dtype=float) - np.asarray(region.u_min, dtype=float)) / 2
    if not np.isfinite(half).all() or rms <= 0.5 * float(half.min()):
        return None
    return (
        f"note: --dither-rms {rms:g} is {rms / float(half.min()):.2g}x the model's training "
        f"input half-range {float(half.min()):.3g}: most of the loops' inputs will be clipped; "
        f"a dither of about {0.2 * float(half.min()):.2g} explores without saturating"
    )
