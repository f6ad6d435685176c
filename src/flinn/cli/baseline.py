"""``flinn baseline``: errors of the analytic feedback linearization."""

from __future__ import annotations

import argparse
from pathlib import Path

from .options import add_results, finish_parser
from .output import check_out, progress, write_json
from .system_choice import load_system

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``baseline`` to the subcommands."""
    p = sub.add_parser("baseline", help="errors of the analytic feedback linearization")
    p.add_argument("--data", required=True, help="test data, .npz or .csv")
    p.add_argument("--system", help="true system (default: the one the dataset names)")
    p.add_argument(
        "--exact",
        action="store_true",
        help="use the exact model instead of the paper's uncertain one",
    )
    add_results(p)
    finish_parser(p, run)


def run(args: argparse.Namespace) -> int:
    """Print the analytic baseline's error table on ``--data`` (and write ``--json``)."""
    from ..data import Dataset
    from ..evaluation import format_error_table
    from ..evaluation.baseline import evaluate_analytic
    from ..evaluation.evaluate import horizons_within

    check_out(args, args.json, "--json", {"--data": args.data})
    dataset = Dataset.load(args.data)
    system = load_system(args.system, dataset.system)
    horizons = horizons_within(dataset, args.horizons)
    with progress(dataset.num_trajectories, "analytic baseline") as done:
        evaluation = evaluate_analytic(
            dataset,
            system,
            model_system=system if args.exact else None,
            horizons=horizons,
            progress=done,
        )
    label = "exact model" if args.exact else "paper's uncertain model"
    print(
        f"analytic baseline on {dataset.num_trajectories} trajectories of {args.data} "
        f"({system.name}, {label}; input from {evaluation.input_source})"
    )
    print(format_error_table({"analytic": evaluation.stats}, dataset.state_names))
    if evaluation.unconverged:
        print(
            f"note: mapping z back to x did not converge at {evaluation.unconverged} samples "
            "(Newton's last iterate is used there)"
        )
    if evaluation.resimulation_error > 1e-3:
        print(
            f"warning: re-integrating {system.name} from the recorded initial states differs "
            f"from the data by up to {evaluation.resimulation_error:.3g}: is --system right?"
        )
    if args.json:
        payload = {
            "system": system.name,
            "state_names": list(dataset.state_names),
            "horizons": list(evaluation.stats.horizons),
            "analytic": evaluation.to_json(),
        }
        write_json(Path(args.json), payload)
        print(f"wrote {args.json}")
    return 0
