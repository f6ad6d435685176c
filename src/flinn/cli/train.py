"""``flinn train``: learn a feedback linearization (a new run, ``--resume`` or ``--init``)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import FlinnError
from .options import finish_parser, positive_float, positive_int, seed
from .train_control import add_arguments as add_control_arguments
from .train_control import control_plant, record_control_plant, train_control_stage

if TYPE_CHECKING:
    from ..training.prior import PriorFit

__all__ = ["add_parser", "run", "training_config"]

#: The options that override a field of the same name in the training config.
_CONFIG_OVERRIDES = ("epochs", "learning_rate", "max_minutes", "seed", "strategy")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``train`` to the subcommands."""
    p = sub.add_parser("train", help="learn a feedback linearization")
    p.add_argument(
        "--system",
        help="without --data: simulate this system's training set (the paper's; C1: 300 runs "
        "of 0.2 s for the predictor and the paper's for the control model); with --data: the "
        "system the logs came from (its recipe, L1 weights and two-stage zero-input data)",
    )
    p.add_argument(
        "--data",
        action="append",
        help="training data, .npz or .csv (repeat to train on several files together)",
    )
    p.add_argument(
        "--config",
        help="TOML configuration laid over the system's recipe: its keys replace the "
        "recipe's (see a run folder's config.toml)",
    )
    p.add_argument("--out", help="run folder (default: a new dated folder under runs/)")
    p.add_argument("--resume", metavar="RUN", help="continue an interrupted run")
    p.add_argument(
        "--init",
        metavar="RUN",
        help="fine-tune this trained run (or checkpoint) on its own data plus --data, with "
        "its own config: a run with a control model fine-tunes that one (the model its "
        "controllers use) as one more identification round",
    )
    p.add_argument("--epochs", type=positive_int, help="override the config's epochs")
    p.add_argument(
        "--learning-rate", type=positive_float, help="override the config's learning rate"
    )
    p.add_argument("--max-minutes", type=positive_float, help="wall-clock budget")
    p.add_argument("--seed", type=seed, help="override the config's seed")
    p.add_argument("--strategy", choices=["joint", "two-stage"], help="override the strategy")
    p.add_argument(
        "--outputs",
        nargs="+",
        metavar="STATE",
        help="the state a controller integrates for each input, by name or index "
        "(default: a built-in system's, else inferred from the data)",
    )
    p.add_argument(
        "--prior",
        metavar="PRIOR",
        help="start from a nominal model's feedback linearization and learn corrections: "
        "'nominal' (a built-in system's uncertain model, the analytic baseline's), "
        "'sindyc' (SINDYc's model of the training split, saved as prior.py in the run "
        "folder; needs flinn[peers]) or path/to/file.py:NAME (a FunctionSystem with f and "
        "g); its Algorithm 1 ramps v over each sample unless the config sets "
        "model.input_hold, and it trains at learning rate 0.001 unless --learning-rate or "
        "the config sets one (docs/prior.md)",
    )
    add_control_arguments(p)
    finish_parser(p, run, device=True)


def run(args: argparse.Namespace) -> int:
    """Train (or resume, or fine-tune); the exit code 130 if the run was interrupted."""
    from ..training.run import start_run

    if args.resume:
        return _resume(args)
    if not args.system and not args.data and not args.init:
        raise FlinnError("give --data (your logs) or --system (simulate the paper's data)")
    overrides = {name: getattr(args, name) for name in _CONFIG_OVERRIDES}
    outputs = tuple(args.outputs) if args.outputs else None
    config = training_config(args, **overrides, outputs=outputs)
    if args.prior is not None:
        config = config.replace(model=dataclasses.replace(config.model, prior=args.prior))
    plant = control_plant(args)
    if args.plant is not None:
        _check_plant(args.plant)
    result = start_run(
        config,
        args.out,
        data=args.data,
        system=args.system,
        device=args.device,
        log=print,
        init=args.init,
        control_plant=plant,
        prior_fit=_prior_fit(args.prior),
    )
    return _report_training(result, args)


def _prior_fit(prior: str | None) -> PriorFit | None:
    """SINDYc's fit for ``--prior sindyc`` (MissingExtra now, not after the data, without
    pysindy); None for any other prior."""
    if prior != "sindyc":
        return None
    from ..evaluation.peers.sindyc import require_pysindy
    from ..evaluation.peers.sindyc_prior import sindyc_prior

    require_pysindy()
    return sindyc_prior


def _check_plant(spec: str) -> None:
    """Refuse, before any training, a ``--plant`` spec that cannot make a plant."""
    from ..plants import plant_from_spec
    from ..systems import get_system

    kind, _, name = spec.strip().partition(":")
    if kind == "system":
        get_system(name)  # a built-in is sampled at the model's dt, known after training
    else:
        plant_from_spec(spec)


def _resume(args: argparse.Namespace) -> int:
    """``--resume RUN``: continue it as it was, refusing options it would ignore."""
    from ..training.run import resume_run

    if args.init or (args.data and len(args.data) > 1):
        raise FlinnError("--resume continues a run as it was: give at most one --data, no --init")
    ignored = ("system", "config", "out", *_CONFIG_OVERRIDES, "outputs", "prior")
    given = [_flag(name) for name in ignored if getattr(args, name) is not None]
    if given:
        raise FlinnError(
            f"--resume continues {args.resume} with its own config.toml, so "
            f"{', '.join(given)} would be ignored: leave {'it' if len(given) == 1 else 'them'} "
            "out (to train on with other settings, use --init)"
        )
    if args.plant is not None:
        _check_plant(args.plant)
    data = args.data[0] if args.data else None
    result = resume_run(args.resume, data=data, device=args.device, log=print)
    if args.plant is not None and result.stopped != "interrupted":
        record_control_plant(Path(result.run_dir), args.plant)
    return _report_training(result, args)


def _flag(dest: str) -> str:
    """The option whose value argparse stores as ``dest``: ``max_minutes`` -> ``--max-minutes``."""
    return "--" + dest.replace("_", "-")


def training_config(args: argparse.Namespace, **overrides: object):  # noqa: ANN201
    """The system's recipe (with ``--init``: the initial model's own configuration),
    ``--config`` laid over it, the options the user gave on top; a new ``--prior`` model's
    learning rate is :data:`~flinn.training.prior.PRIOR_LEARNING_RATE` unless one was given."""
    from ..training.initial_model import initial_model
    from ..training.prior import PRIOR_LEARNING_RATE
    from ..training.recipes import choose_config
    from ..training.toml_format import load_toml

    base = initial_model(args.init).config if getattr(args, "init", None) else None
    chosen = choose_config(args.system, args.config, base)
    print(chosen.describe())
    config = chosen.config.replace(**{k: v for k, v in overrides.items() if v is not None})
    in_file = args.config is not None and "learning_rate" in load_toml(args.config)
    chose_rate = overrides.get("learning_rate") is not None or in_file
    if getattr(args, "prior", None) and base is None and not chose_rate:
        rate = PRIOR_LEARNING_RATE
        print(f"learning rate {rate:g}, a new prior model's (--learning-rate sets another)")
        config = config.replace(learning_rate=rate)
    return config


def _report_training(result, args: argparse.Namespace) -> int:  # noqa: ANN001
    """Print the outcome, then train the control model (:mod:`.train_control`)."""
    from ..training.distributed import is_follower

    if is_follower():  # under torchrun, rank 0 reports for every rank
        return 130 if result.stopped == "interrupted" else 0
    where = "the start" if result.best_epoch < 0 else f"epoch {result.best_epoch}"
    print(
        f"training stopped ({result.stopped}) after {len(result.history)} epochs, "
        f"{result.seconds:.0f} s; best validation error {result.best_validation_error:.4g} "
        f"(mean |x_hat - x| / std_x) at {where}"
    )
    print(f"results in {result.run_dir}")
    if result.stopped == "interrupted":
        return 130
    return train_control_stage(args, Path(result.run_dir))
