"""``flinn reproduce``: the paper's studies for a system, as a report."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import FlinnError
from .options import finish_parser
from .system_choice import load_system

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``reproduce`` to the subcommands."""
    p = sub.add_parser("reproduce", help="the paper's studies for a system, as a report")
    p.add_argument(
        "system",
        nargs="?",
        default="c1",
        help="c1, c2, c3, arm, mixed or all (the paper's c1-c3; default c1)",
    )
    p.add_argument(
        "--budget",
        choices=["quick", "paper"],
        default="quick",
        help="quick: a few epochs per model, a first look (default); paper: full trainings "
        "(fixed epochs, with a wall-clock guard)",
    )
    p.add_argument("--out", help="report folder (default: reports/<system>-<budget>-<date>)")
    p.add_argument("--model", help="reuse this trained run folder instead of training")
    finish_parser(p, run, device=True)


def run(args: argparse.Namespace) -> int:
    """Run the studies of each system named and write one report folder for each."""
    from ..reproduce import reproduce

    names = ["c1", "c2", "c3"] if args.system == "all" else [args.system]
    if args.model and len(names) > 1:
        raise FlinnError("--model names one trained run: reproduce one system with it")
    for name in names:
        load_system(name)  # fails before any work
    for name in names:
        out = Path(args.out) / name if args.out and len(names) > 1 else args.out
        folder = reproduce(
            name, args.budget, out, model_run=args.model, device=args.device, log=print
        )
        print(f"open {folder / 'report.html'} (or report.md) to read the results")
    return 0
