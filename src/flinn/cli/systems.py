"""``flinn systems``: list the built-in systems."""

from __future__ import annotations

import argparse

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``systems`` to the subcommands."""
    p = sub.add_parser("systems", help="list the built-in systems")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Print one line per built-in system: its sizes, its paper data and what it is."""
    from ..systems import get_system, is_multi_input, system_names

    for name in system_names():
        system = get_system(name)
        paper = system.paper
        sizes = (
            f"{paper.trajectories} x {paper.duration:g} s at {paper.rate:g} Hz" if paper else "-"
        )
        doc = (type(system).__doc__ or "").strip().splitlines()[0]
        # The input count only where there are several, so single-input lines read as before.
        dims = f"n={system.n}" + (f" m={system.m}" if is_multi_input(system) else "")
        print(f"{name:6s} {dims}  paper data: {sizes:26s} {doc}")
    return 0
