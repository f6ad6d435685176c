"""``flinn tune``: search training hyper-parameters (Optuna; flinn[tune])."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import FlinnError
from .options import finish_parser, positive_float, positive_int, seed
from .train import training_config

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``tune`` to the subcommands."""
    p = sub.add_parser("tune", help="search training hyper-parameters (Optuna; flinn[tune])")
    p.add_argument("--system", help="simulate this system's paper training set (no --data)")
    p.add_argument("--data", help="training data, .npz or .csv (your logs)")
    p.add_argument("--trials", type=positive_int, required=True, help="trials this process runs")
    p.add_argument("--study", help="study name (default: the system or the data file's name)")
    p.add_argument(
        "--storage",
        help="Optuna storage URL (sqlite:///tune.db, postgresql://...) or journal file, shared "
        "by every process of the study (default: OUT/study.journal)",
    )
    p.add_argument("--out", help="search folder (default: runs/tune-<study>)")
    p.add_argument("--config", help="base TOML configuration, laid over the system's recipe")
    p.add_argument(
        "--max-minutes-per-trial", type=positive_float, help="wall-clock budget of each trial"
    )
    p.add_argument("--epochs", type=positive_int, help="epochs per trial (override the config)")
    p.add_argument("--seed", type=seed, help="override the config's seed")
    finish_parser(p, run, device=True)


def run(args: argparse.Namespace) -> int:
    """Run ``--trials`` trials of the study; the exit code 1 while no trial has completed."""
    from ..training.tuning import default_study_name, require_optuna, tune

    require_optuna()  # before any work
    if bool(args.system) == bool(args.data):
        raise FlinnError("give exactly one of --system (simulate its data) and --data FILE")
    config = training_config(
        args, epochs=args.epochs, max_minutes=args.max_minutes_per_trial, seed=args.seed
    )
    study = args.study or default_study_name(args.system, args.data)
    result = tune(
        args.trials,
        Path(args.out) if args.out else Path("runs") / f"tune-{study}",
        system=args.system,
        data=args.data,
        config=config,
        study=study,
        storage=args.storage,
        device=args.device,
        log=print,
    )
    print(
        f"study {result.study!r} ({result.storage}): {result.complete} complete, "
        f"{result.pruned} pruned, {result.failed} failed"
    )
    if result.best_config is None:
        print(f"no trial has completed yet; see {result.provenance}")
        return 1
    print(
        f"best validation error {result.best_value:.4g} (trial {result.best_trial}); "
        f"train it with: flinn train --config {result.best_config} ..."
    )
    return 0
