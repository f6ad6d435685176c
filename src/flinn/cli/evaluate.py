"""``flinn evaluate``: errors of a trained model next to the analytic one and its peers."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from ..errors import FlinnError
from .model_logs import logs_for_model
from .options import add_model, add_results, finish_parser
from .output import check_out, progress, write_json
from .system_choice import load_system

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``evaluate`` to the subcommands."""
    p = sub.add_parser("evaluate", help="errors of a trained model next to the analytic one")
    add_model(p)
    p.add_argument("--data", required=True, help="test data, .npz or .csv")
    p.add_argument("--system", help="true system for the baseline (default: the data's)")
    p.add_argument("--no-baseline", action="store_true", help="skip the analytic baseline")
    p.add_argument(
        "--exact-baseline",
        action="store_true",
        help="baseline with the exact model instead of the paper's uncertain one",
    )
    p.add_argument(
        "--baselines",
        metavar="LIST",
        help="comma-separated: analytic, dmdc, edmdc, edmdc-lifted, sindyc, sindyc-discrete, "
        "sindyc-fl (default: analytic when the system is known)",
    )
    p.add_argument(
        "--train-data",
        metavar="FILE",
        help="training data for the peers (default: the data the run trained on, as its "
        "source.json names them)",
    )
    add_results(p)
    finish_parser(p, run)


def run(args: argparse.Namespace) -> int:
    """Evaluate the model on ``--data``, print the error tables (and write ``--json``)."""
    from ..data import Dataset
    from ..evaluation.evaluate import evaluate_model
    from ..training import load_run

    analytic, peers = _baselines(args.baselines)
    inputs = {"--data": args.data, "the model": args.model, "--train-data": args.train_data}
    check_out(args, args.json, "--json", inputs)
    ckpt = load_run(args.model)
    dataset = logs_for_model(Dataset.load(args.data), ckpt.info)
    system = None
    if analytic and not args.no_baseline:
        if args.system or dataset.system:
            system = load_system(args.system, dataset.system)
        elif args.baselines:
            raise FlinnError("the analytic baseline needs a system: give --system")
    known = system
    if known is None and "sindyc-fl" in peers and (args.system or dataset.system):
        # sindyc-fl runs like the analytic baseline where the true system is known; with
        # logs of an unknown system it uses the recorded states instead.
        with contextlib.suppress(FlinnError):
            known = load_system(args.system, dataset.system)
    train = _peer_training_data(args.train_data, args.model) if peers else None
    if peers:
        count = train.num_trajectories
        print(f"fitting {', '.join(peers)} on {count} training trajectories", file=sys.stderr)

    def skipped(name: str, message: str) -> None:
        print(f"skipping {name}: {message}", file=sys.stderr)

    with progress(dataset.num_trajectories, "analytic baseline", system is not None) as done:
        ev = evaluate_model(
            ckpt.model,
            dataset,
            system,
            horizons=args.horizons,
            exact_baseline=args.exact_baseline,
            baseline_progress=done,
            peers=peers,
            train=train,
            on_missing_extra=skipped,
            peer_system=known,
            peer_log=lambda line: print(line, file=sys.stderr, flush=True),
        )
    _print_evaluation(args, ev, dataset, system)
    if ckpt.model.config.input_hold == "foh":
        print(
            "learned: Algorithm 1 with v ramped over each sample to v(x[k+1], u[k]) "
            "(input_hold = 'foh', the default with a prior; docs/prior.md)"
        )
    if args.json:
        write_json(Path(args.json), ev.to_json())
        print(f"wrote {args.json}")
    return 0


def _print_evaluation(args: argparse.Namespace, ev, dataset, system) -> None:  # noqa: ANN001
    """The error table of every model, the single-step errors and each peer's fit."""
    from ..evaluation import format_error_table

    results = {"learned": ev.learned}
    if ev.analytic is not None:
        results["analytic"] = ev.analytic.stats
    if ev.prior is not None:
        results["prior"] = ev.prior.stats
    results.update({name: p.stats for name, p in ev.peers.items() if p.stats is not None})
    print(
        f"{args.model} on {dataset.num_trajectories} trajectories of {args.data}"
        + (f" (analytic: {ev.analytic.model} model of {system.name})" if ev.analytic else "")
    )
    print(format_error_table(results, dataset.state_names))
    single = ", ".join(
        f"{name} {m:.3g}" for name, m in zip(dataset.state_names, ev.single_step.mean, strict=True)
    )
    print(f"single-step mean |error| over {ev.single_step.count} samples: {single}")
    for name, p in ev.peers.items():
        chosen = ", ".join(f"{k}={v}" for k, v in p.hyperparameters.items()) or "-"
        print(
            f"{name}: fit {p.fit_seconds:.3g} s (search {p.selection_seconds:.3g} s), "
            f"blown up {p.blown_up_fraction:.0%}, chosen on validation: {chosen}"
        )


def _baselines(text: str | None) -> tuple[bool, list[str]]:
    """``--baselines``: (run the analytic baseline?, peer names); default analytic only."""
    from ..evaluation.peers import peer_names

    if text is None:
        return True, []
    names = [t.strip() for t in text.split(",") if t.strip()]
    known = ["analytic", *peer_names()]
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise FlinnError(
            f"--baselines: unknown {', '.join(map(repr, unknown)) or 'empty list'}; "
            f"choose from {', '.join(known)}"
        )
    return "analytic" in names, list(dict.fromkeys(n for n in names if n != "analytic"))


def _peer_training_data(path: str | None, model: str):  # noqa: ANN202
    """The peers' training data: ``--train-data``, else the data the run folder trained on
    (its ``source.json``: its own data.npz, or the user's file)."""
    from ..data import Dataset
    from ..training.run_folder import RunFolder

    if path:
        return Dataset.load(path)
    own = RunFolder(Path(model)).training_data() if Path(model).is_dir() else None
    if own is not None:
        print(f"the peers train on {own}, the run's training data", file=sys.stderr)
        return Dataset.load(own)
    raise FlinnError(
        f"the peers need training data: give --train-data ({model} does not name a data file "
        "that exists)"
    )
