"""The ``flinn`` command line: parses arguments, calls the library, prints results."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from ._version import __version__
from .errors import FlinnError

__all__ = ["main"]


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _seed(text: str) -> int:
    value = int(text)
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to 2**63 - 1, got {text}")
    return value


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite positive number, got {text}")
    return value


def _nonnegative_float(text: str) -> float:
    value = float(text)
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be zero or a finite positive number, got {text}")
    return value


def _input_limit(text: str) -> float:
    """``--u-limit``: positive, and within float32 (the model's inputs are float32)."""
    value = _positive_float(text)
    if value > _FLOAT32_MAX:
        raise argparse.ArgumentTypeError(f"must be at most {_FLOAT32_MAX:.4g}, got {text}")
    return value


_FLOAT32_MAX = float(np.finfo(np.float32).max)


class _Parser(argparse.ArgumentParser):
    """argparse that takes ``-1e9`` and ``-inf`` as values (its own rule knows only ``-1``
    and ``-1.5``), so every numeric list option accepts negative numbers."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-inf(inity)?$", re.IGNORECASE
        )


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--threads",
        type=_positive_int,
        default=None,
        help="torch threads (default: $FLINN_THREADS or 1)",
    )


def _add_force(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--force", action="store_true", help="replace an output file that already exists"
    )


def _add_device(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda[:N]")


def _add_results(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--horizons",
        type=_positive_float,
        nargs="+",
        default=None,
        metavar="SECONDS",
        help="default: 0.1 0.5 1 2 (those within the data)",
    )
    p.add_argument("--json", help="write the results as JSON to this file")
    _add_force(p)


def _add_plant(p: argparse.ArgumentParser, system_help: str) -> None:
    """``--system NAME`` or ``--plant SPEC``, one of them required (collect, control)."""
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--system", help=system_help)
    where.add_argument(
        "--plant",
        metavar="SPEC",
        help="any plant: gymnasium:ENV_ID (e.g. gymnasium:Pendulum-v1), path/to/file.py:NAME "
        "(a class or factory of a plant), or system:NAME",
    )


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="flinn",
        description="Learn feedback linearizations of unknown control-affine systems from data.",
    )
    parser.add_argument("--version", action="version", version=f"flinn {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("systems", help="list the built-in systems")
    p.set_defaults(handler=_cmd_systems)

    p = sub.add_parser("simulate", help="simulate a system with the paper's excitation")
    p.add_argument("--system", required=True, help="system name (see `flinn systems`)")
    p.add_argument("--trajectories", type=_positive_int, help="default: the paper's count")
    p.add_argument("--duration", type=_positive_float, help="seconds (default: the paper's)")
    p.add_argument("--rate", type=_positive_float, help="sampling rate in Hz (default: paper's)")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--substeps", type=_positive_int, default=10, help="RK4 steps per sample")
    p.add_argument(
        "--measurement-noise",
        type=_nonnegative_float,
        default=0.0,
        metavar="VAR",
        help="variance of Gaussian measurement noise",
    )
    p.add_argument(
        "--process-noise",
        type=_nonnegative_float,
        default=0.0,
        metavar="VAR",
        help="variance of Gaussian process noise per sample",
    )
    p.add_argument("--out", required=True, help="output file, .npz or .csv")
    _add_force(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_simulate)

    p = sub.add_parser("baseline", help="errors of the analytic feedback linearization")
    p.add_argument("--data", required=True, help="test data, .npz or .csv")
    p.add_argument("--system", help="true system (default: the one the dataset names)")
    p.add_argument(
        "--exact",
        action="store_true",
        help="use the exact model instead of the paper's uncertain one",
    )
    _add_results(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_baseline)

    p = sub.add_parser("train", help="learn a feedback linearization")
    p.add_argument(
        "--system",
        help="without --data: simulate this system's paper training set; with --data: the "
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
        help="fine-tune this trained run (or checkpoint) on its own data plus --data",
    )
    p.add_argument("--epochs", type=_positive_int, help="override the config's epochs")
    p.add_argument(
        "--learning-rate", type=_positive_float, help="override the config's learning rate"
    )
    p.add_argument("--max-minutes", type=_positive_float, help="wall-clock budget")
    p.add_argument("--seed", type=_seed, help="override the config's seed")
    p.add_argument("--strategy", choices=["joint", "two-stage"], help="override the strategy")
    p.add_argument(
        "--outputs",
        nargs="+",
        metavar="STATE",
        help="the state a controller integrates for each input, by name or index "
        "(default: a built-in system's, else inferred from the data)",
    )
    _add_device(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_train)

    p = sub.add_parser("predict", help="open-loop predictions of a trained model")
    p.add_argument("--model", required=True, help="run folder or .safetensors checkpoint")
    p.add_argument("--data", required=True, help="data to predict, .npz or .csv")
    p.add_argument("--out", required=True, help="predicted trajectories, .npz or .csv")
    _add_force(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_predict)

    p = sub.add_parser("evaluate", help="errors of a trained model next to the analytic one")
    p.add_argument("--model", required=True, help="run folder or .safetensors checkpoint")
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
    _add_results(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_evaluate)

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
    _add_device(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_reproduce)

    p = sub.add_parser("tune", help="search training hyper-parameters (Optuna; flinn[tune])")
    p.add_argument("--system", help="simulate this system's paper training set (no --data)")
    p.add_argument("--data", help="training data, .npz or .csv (your logs)")
    p.add_argument("--trials", type=_positive_int, required=True, help="trials this process runs")
    p.add_argument("--study", help="study name (default: the system or the data file's name)")
    p.add_argument(
        "--storage",
        help="Optuna storage URL (sqlite:///tune.db, postgresql://...) or journal file, shared "
        "by every process of the study (default: OUT/study.journal)",
    )
    p.add_argument("--out", help="search folder (default: runs/tune-<study>)")
    p.add_argument("--config", help="base TOML configuration, laid over the system's recipe")
    p.add_argument(
        "--max-minutes-per-trial", type=_positive_float, help="wall-clock budget of each trial"
    )
    p.add_argument("--epochs", type=_positive_int, help="epochs per trial (override the config)")
    p.add_argument("--seed", type=_seed, help="override the config's seed")
    _add_device(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_tune)

    p = sub.add_parser("control", help="closed-loop benchmark: learned vs analytic controllers")
    p.add_argument("--model", required=True, help="run folder or .safetensors checkpoint")
    _add_plant(p, "the true system to run the loops on")
    design = p.add_mutually_exclusive_group()
    design.add_argument(
        "--poles",
        type=_finite_float,
        nargs="+",
        metavar="S",
        help="n continuous-time poles, 1/s (default: per system); the learned controller "
        "adds its integrator pole",
    )
    design.add_argument(
        "--lqr",
        type=_finite_float,
        nargs="+",
        metavar="W",
        help="LQR weights: n diagonal entries of Q (on x - x_eq) then R (on u - u_eq)",
    )
    p.add_argument(
        "--x-eq", type=_finite_float, nargs="+", metavar="X", help="non-zero equilibrium"
    )
    p.add_argument("--duration", type=_positive_float, default=5.0, help="seconds (default 5)")
    p.add_argument("--starts", type=_positive_int, default=20, help="initial states (20)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the initial states")
    p.add_argument(
        "--u-limit",
        type=_input_limit,
        default=None,
        help="symmetric input limit (default: the model's training input range)",
    )
    p.add_argument("--no-tracking", action="store_true", help="skip the tracking scenario")
    p.add_argument(
        "--mpc",
        type=_positive_float,
        metavar="HORIZON",
        help="instead: constrained MPC with this horizon (s, 20 moves) against the true "
        "model's nonlinear MPC and the saturated linear law (needs --lqr and --u-limit)",
    )
    p.add_argument(
        "--x-limit",
        nargs="+",
        action="append",
        metavar="ARG",
        help="with --mpc: a state limit, STATE L (|x| <= L) or STATE LO HI, e.g. "
        "--x-limit x2 3 (repeat per state)",
    )
    p.add_argument("--json", help="write the results as JSON to this file")
    p.add_argument("--plots", help="folder for the learned-vs-analytic trace figures")
    _add_force(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_control)

    p = sub.add_parser(
        "collect", help="log the model's own controller with dither on a plant (for --init)"
    )
    p.add_argument("--model", required=True, help="run folder or .safetensors checkpoint")
    _add_plant(p, "the plant (a built-in system) to run")
    p.add_argument("--out", required=True, help="closed-loop logs, .npz or .csv")
    p.add_argument(
        "--targets",
        type=float,  # NaN and inf are refused by identification_data, in its words
        nargs="+",
        required=True,
        metavar="X1",
        help="values of the first output (x1; an arm: q1) to regulate to, in turn (others at 0)",
    )
    p.add_argument("--runs", type=_positive_int, default=40, help="loops in all (40)")
    p.add_argument("--duration", type=_positive_float, default=2.0, help="seconds per loop (2)")
    p.add_argument(
        "--dither-rms", type=_positive_float, default=1.0, help="dither rms, input units (1)"
    )
    p.add_argument(
        "--poles", type=_finite_float, nargs="+", metavar="S", help="n continuous-time poles, 1/s"
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of the starts and the dither")
    p.add_argument(
        "--start-fraction",
        type=_positive_float,
        default=0.25,
        help="loops start within this fraction of the box around each target (0.25)",
    )
    _add_force(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_collect)

    p = sub.add_parser(
        "export",
        help="write a controller or the model's parts for a target",
        description="Write a learned model's controller (regulation to --x-eq) or its parts. "
        "The controller is a pure function (x, q) -> (u, q_next, x_outside, u_outside, "
        "saturated): feed q_next back as q at the next sample, starting from zeros. One "
        "input: x (B, n), q (B,) -> u (B,), q_next (B,), x_outside (B, n), u_outside (B,), "
        "saturated (B,). m >= 2 inputs: q (B, m), one integrator per output, and u, q_next, "
        "u_outside, saturated (B, m). --what model: (x, z) -> phi(x), phi_inverse(z), "
        "alpha(x) (B,) or (B, m), beta(x) (B,) or (B, m, m), A (n, n), B (n, m).",
    )
    p.add_argument("--model", required=True, help="run folder or .safetensors checkpoint")
    p.add_argument("--format", required=True, choices=["onnx", "torchscript", "numpy", "c"])
    p.add_argument("--out", required=True, help="file to write (.onnx, .pt, .npz, .c)")
    p.add_argument(
        "--what",
        choices=["controller", "model"],
        default="controller",
        help="controller: u from x (default); model: phi, phi_inverse, alpha, beta, A, B",
    )
    design = p.add_mutually_exclusive_group()
    design.add_argument(
        "--poles", type=_finite_float, nargs="+", metavar="S", help="n continuous-time poles, 1/s"
    )
    design.add_argument(
        "--lqr",
        type=_finite_float,
        nargs="+",
        metavar="W",
        help="n diagonal entries of Q, then R (m >= 2 inputs: one R, or one per input)",
    )
    p.add_argument("--x-eq", type=_finite_float, nargs="+", metavar="X", help="equilibrium to hold")
    p.add_argument(
        "--outputs",
        type=int,
        nargs="+",
        metavar="I",
        help="state index of each integrated output, one per input (default: the outputs "
        "the model recorded in training, e.g. a two-link arm's joint angles 0 1, else the "
        "first state of each chain; 0 for one input)",
    )
    p.add_argument(
        "--u-limit",
        type=_input_limit,
        default=None,
        help="symmetric input limit (default: the model's training input range)",
    )
    p.add_argument(
        "--dither-rms",
        type=_positive_float,
        nargs="+",
        metavar="RMS",
        help="also write OUT's name + .dither.csv: the dither of identification for control "
        "(rms in input units, one or one per input) to add to u on a plant flinn cannot run",
    )
    p.add_argument(
        "--dither-duration", type=_positive_float, default=2.0, help="seconds per run (2)"
    )
    p.add_argument("--dither-runs", type=_positive_int, default=10, help="runs of dither (10)")
    p.add_argument("--dither-seed", type=_seed, default=0, help="seed of the dither (0)")
    _add_force(p)
    _add_common(p)
    p.set_defaults(handler=_cmd_export)
    return parser


def _cmd_systems(args: argparse.Namespace) -> int:
    from .systems import get_system, is_multi_input, system_names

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


def _load_system(name: str | None, dataset_system: str | None = None):  # noqa: ANN202
    """The system named (or the dataset's), single- or multi-input."""
    from .systems import get_system

    chosen = name or dataset_system
    if not chosen:
        raise FlinnError("the dataset names no system: give --system")
    try:
        system = get_system(chosen)
    except KeyError as exc:
        raise FlinnError(exc.args[0]) from None
    return system


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .generation import simulate_dataset

    system = _load_system(args.system)
    out = Path(args.out)
    if not out.name.lower().endswith((".npz", ".csv", ".csv.gz")):
        raise FlinnError(f"--out must end in .npz, .csv or .csv.gz, got {out.name!r}")
    _check_out(args, args.out)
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


@contextlib.contextmanager
def _progress(total: int, desc: str, enabled: bool = True) -> Iterator[Callable[[int], None]]:
    """A tqdm bar on stderr; yields ``done(count)``, to call with the count finished so far."""
    from tqdm import tqdm

    with tqdm(
        total=total, desc=desc, unit="traj", file=sys.stderr, leave=False, disable=not enabled
    ) as bar:
        yield lambda done: bar.update(done - bar.n)


def _run_baseline(dataset, system, exact: bool, horizons):  # noqa: ANN001, ANN201
    """Analytic baseline on ``dataset`` with a progress bar; returns a BaselineEvaluation."""
    from .evaluation.baseline import evaluate_analytic

    with _progress(dataset.num_trajectories, "analytic baseline") as done:
        return evaluate_analytic(
            dataset,
            system,
            model_system=system if exact else None,
            horizons=horizons,
            progress=done,
        )


def _cmd_baseline(args: argparse.Namespace) -> int:
    from .data import Dataset
    from .evaluation import format_error_table
    from .evaluation.evaluate import horizons_within

    _check_out(args, args.json, "--json", {"--data": args.data})
    dataset = Dataset.load(args.data)
    system = _load_system(args.system, dataset.system)
    horizons = horizons_within(dataset, args.horizons)
    evaluation = _run_baseline(dataset, system, args.exact, horizons)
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
        _write_json(Path(args.json), payload)
        print(f"wrote {args.json}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from .training.run import resume_run, start_run

    if args.resume:
        if args.init or (args.data and len(args.data) > 1):
            raise FlinnError(
                "--resume continues a run as it was: give at most one --data, no --init"
            )
        given = [
            flag
            for flag, value in (
                ("--system", args.system),
                ("--config", args.config),
                ("--out", args.out),
                ("--epochs", args.epochs),
                ("--learning-rate", args.learning_rate),
                ("--max-minutes", args.max_minutes),
                ("--seed", args.seed),
                ("--strategy", args.strategy),
                ("--outputs", args.outputs),
            )
            if value is not None
        ]
        if given:
            raise FlinnError(
                f"--resume continues {args.resume} with its own config.toml, so "
                f"{', '.join(given)} would be ignored: leave {'it' if len(given) == 1 else 'them'} "
                "out (to train on with other settings, use --init)"
            )
        data = args.data[0] if args.data else None
        result = resume_run(args.resume, data=data, device=args.device, log=print)
        return _report_training(result)
    if not args.system and not args.data and not args.init:
        raise FlinnError("give --data (your logs) or --system (simulate the paper's data)")
    config = _training_config(
        args,
        epochs=args.epochs,
        max_minutes=args.max_minutes,
        seed=args.seed,
        strategy=args.strategy,
        learning_rate=args.learning_rate,
        outputs=tuple(args.outputs) if args.outputs else None,
    )
    result = start_run(
        config,
        args.out,
        data=args.data,
        system=args.system,
        device=args.device,
        log=print,
        init=args.init,
    )
    return _report_training(result)


def _training_config(args: argparse.Namespace, **overrides: object):  # noqa: ANN202
    """The system's recipe, ``--config`` laid over it, the options the user gave on top."""
    from .training.recipes import choose_config

    chosen = choose_config(args.system, args.config)
    print(chosen.describe())
    return chosen.config.replace(**{k: v for k, v in overrides.items() if v is not None})


def _report_training(result) -> int:  # noqa: ANN001
    from .training.distributed import is_follower

    if is_follower():  # under torchrun, rank 0 reports for every rank
        return 130 if result.stopped == "interrupted" else 0
    print(
        f"training stopped ({result.stopped}) after {len(result.history)} epochs, "
        f"{result.seconds:.0f} s; best validation error {result.best_validation_error:.4g} "
        f"(mean |x_hat - x| / std_x) at epoch {result.best_epoch}"
    )
    print(f"results in {result.run_dir}")
    return 130 if result.stopped == "interrupted" else 0


def _cmd_predict(args: argparse.Namespace) -> int:
    from .data import Dataset
    from .evaluation.prediction import predict_dataset
    from .feedback import TrustRegion
    from .training import load_run

    _check_out(args, args.out, "--out", {"--data": args.data, "the model": args.model})
    ckpt = load_run(args.model)
    dataset = _logs_for_model(Dataset.load(args.data), ckpt.info)
    preds = predict_dataset(ckpt.model, dataset)
    u = [t.u for t in dataset]
    domain = _domain_report(TrustRegion.of_model(ckpt.model), dataset)
    out = Dataset(
        np.stack(preds) if dataset.is_dense else preds,
        np.stack(u) if dataset.is_dense else u,
        dataset.dt,
        dataset.system,
        dataset.state_names,
        metadata={
            "prediction": {"model": str(args.model), "data": str(args.data)},
            "out_of_domain": domain,
        },
    )
    if Path(args.out).suffix == ".csv":
        out.to_csv(args.out)
    else:
        out.save(args.out)
    print(f"wrote {args.out}: open-loop predictions of {len(preds)} trajectories")
    outside = ", ".join(
        f"{name} {f:.1%}" for name, f in zip(dataset.state_names, domain["x_fraction"], strict=True)
    )
    print(
        f"outside the model's training domain: {domain['samples_fraction']:.1%} of samples "
        f"(states: {outside}; input {domain['u_fraction']:.1%})"
    )
    return 0


def _check_out(
    args: argparse.Namespace,
    path: str | None,
    option: str = "--out",
    inputs: dict[str, str | None] | None = None,
) -> None:
    """The one rule for a file a command writes (:mod:`flinn.output_paths`), before any work."""
    from .output_paths import check_output_file

    if path is not None:
        check_output_file(path, option, inputs=inputs, force=getattr(args, "force", False))


def _logs_for_model(dataset, info: dict):  # noqa: ANN001, ANN202
    """``dataset`` with its state columns matched to the model's by name.

    Columns in another order are put in the model's; names that are not the model's are
    used by position, with a warning on stderr (they were used that way before names were
    checked; a later version may refuse them).
    """
    names = info.get("state_names")
    if not names or tuple(names) == dataset.state_names or len(names) != dataset.n:
        return dataset
    if sorted(names) == sorted(dataset.state_names):
        print(
            f"flinn: the data's state columns {', '.join(dataset.state_names)} are put in the "
            f"model's order: {', '.join(names)}",
            file=sys.stderr,
        )
        return dataset.with_state_order(names)
    print(
        f"flinn: warning: the data's states ({', '.join(dataset.state_names)}) are not the "
        f"model's ({', '.join(names)}); using them by position",
        file=sys.stderr,
    )
    return dataset


def _domain_report(region, dataset) -> dict:  # noqa: ANN001
    """Fractions of the logged samples outside the training domain (the trust region)."""
    x = np.concatenate([t.x for t in dataset])
    u = np.concatenate([t.u for t in dataset])
    flags = region.flags(x, u)
    return {
        "known": region.known,
        "samples_fraction": float(flags.out_of_domain.mean()),
        "x_fraction": flags.x_outside.mean(axis=0).tolist(),
        "u_fraction": float(flags.u_outside.mean()),
        "domain": region.to_dict(),
    }


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .data import Dataset
    from .evaluation import format_error_table
    from .evaluation.evaluate import evaluate_model
    from .training import load_run

    analytic, peers = _baselines(args.baselines)
    inputs = {"--data": args.data, "the model": args.model, "--train-data": args.train_data}
    _check_out(args, args.json, "--json", inputs)
    ckpt = load_run(args.model)
    dataset = _logs_for_model(Dataset.load(args.data), ckpt.info)
    system = None
    if analytic and not args.no_baseline:
        if args.system or dataset.system:
            system = _load_system(args.system, dataset.system)
        elif args.baselines:
            raise FlinnError("the analytic baseline needs a system: give --system")
    known = system
    if known is None and "sindyc-fl" in peers and (args.system or dataset.system):
        # sindyc-fl runs like the analytic baseline where the true system is known; with
        # logs of an unknown system it uses the recorded states instead.
        with contextlib.suppress(FlinnError):
            known = _load_system(args.system, dataset.system)
    train = _peer_training_data(args.train_data, args.model) if peers else None
    if peers:
        count = train.num_trajectories
        print(f"fitting {', '.join(peers)} on {count} training trajectories", file=sys.stderr)

    def skipped(name: str, message: str) -> None:
        print(f"skipping {name}: {message}", file=sys.stderr)

    with _progress(dataset.num_trajectories, "analytic baseline", system is not None) as done:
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
    results = {"learned": ev.learned}
    if ev.analytic is not None:
        results["analytic"] = ev.analytic.stats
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
    if args.json:
        _write_json(Path(args.json), ev.to_json())
        print(f"wrote {args.json}")
    return 0


def _baselines(text: str | None) -> tuple[bool, list[str]]:
    """``--baselines``: (run the analytic baseline?, peer names); default analytic only."""
    from .evaluation.peers import peer_names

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
    from .data import Dataset
    from .training.run_folder import RunFolder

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


def _write_json(path: Path, payload: dict) -> None:
    from .atomic import atomic_write_text

    if Path(path).is_dir():
        raise FlinnError(f"--json {path} is a folder: give the name of the file to write")
    atomic_write_text(path, json.dumps(payload, indent=2) + "\n")


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce

    names = ["c1", "c2", "c3"] if args.system == "all" else [args.system]
    if args.model and len(names) > 1:
        raise FlinnError("--model names one trained run: reproduce one system with it")
    for name in names:
        _load_system(name)  # fails before any work
    for name in names:
        out = Path(args.out) / name if args.out and len(names) > 1 else args.out
        folder = reproduce(
            name, args.budget, out, model_run=args.model, device=args.device, log=print
        )
        print(f"open {folder / 'report.html'} (or report.md) to read the results")
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from .training.tuning import default_study_name, require_optuna, tune

    require_optuna()  # before any work
    if bool(args.system) == bool(args.data):
        raise FlinnError("give exactly one of --system (simulate its data) and --data FILE")
    config = _training_config(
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


def _cmd_collect(args: argparse.Namespace) -> int:
    from .evaluation.identification import identification_data
    from .training import load_run

    _check_out(args, args.out, "--out", {"the model": args.model})
    model = load_run(args.model).model
    model.eval()
    system = _load_plant(args, model)
    data = identification_data(
        model,
        system,
        args.targets,
        runs=args.runs,
        duration=args.duration,
        dither_rms=args.dither_rms,
        poles=None if args.poles is None else _stable_poles(args.poles),
        seed=args.seed,
        start_fraction=args.start_fraction,
    )
    if Path(args.out).suffix == ".csv":
        data.to_csv(args.out)
    else:
        data.save(args.out)
    print(f"wrote {args.out}: {data.num_trajectories} closed-loop runs")
    print(f"fine-tune with: flinn train --init {args.model} --data {args.out}")
    return 0


def _cmd_control(args: argparse.Namespace) -> int:
    from .evaluation.control_benchmark import BenchmarkConfig, run_control_benchmark
    from .evaluation.control_plots import plot_benchmark
    from .evaluation.plots import save_figure
    from .training import load_run

    _check_out(args, args.json, "--json", {"the model": args.model})
    if args.plots:
        from .output_paths import check_output_folder

        figures = [
            f"{sc}.{ext}" for sc in ("origin", "equilibrium", "tracking") for ext in ("png", "pdf")
        ]
        check_output_folder(args.plots, "--plots", figures, force=args.force)
    model = load_run(args.model).model
    model.eval()
    system = _load_plant(args, model)
    inputs = int(getattr(model, "m", 1))
    lqr = None
    if args.lqr is not None:
        n = system.n
        if inputs > 1 and len(args.lqr) == n + inputs:  # R per input
            lqr = (np.diag(args.lqr[:n]), np.asarray(args.lqr[n:]))
        elif len(args.lqr) != n + 1:
            extra = f" (or {n + inputs}, one R per input)" if inputs > 1 else ""
            raise FlinnError(
                f"--lqr needs {n} diagonal entries of Q and one R ({n + 1} numbers{extra}), "
                f"got {len(args.lqr)}"
            )
        else:
            lqr = (np.diag(args.lqr[:-1]), args.lqr[-1])
    if args.mpc is not None or args.x_limit:
        return _control_mpc(args, model, system, lqr)
    config = BenchmarkConfig(
        poles=None if args.poles is None else _stable_poles(args.poles),
        lqr=lqr,
        x_eq=args.x_eq,
        duration=args.duration,
        starts=args.starts,
        seed=args.seed,
        u_limit=args.u_limit,
        tracking=not args.no_tracking,
    )
    bench = run_control_benchmark(model, system, config, progress=print)
    result = bench.to_dict()
    for note in result.get("notes", []):
        print(f"note: {note}")
    for name, entry in result["scenarios"].items():
        print(f"{name}: target {np.round(entry['x_target'], 4).tolist()}")
        for key in ("learned", "analytic_exact", "analytic_wrong"):
            if key in entry:
                print(f"  {key:15s} {_control_line(entry[key])}")
        design = result["designs"].get(f"{name}/learned", {})
        if "poles_on_plant" in design:
            print(f"  learned loop's poles: {_poles_line(design)}")
    if args.plots:
        for sc in bench.scenarios:
            paths = save_figure(
                plot_benchmark(bench, sc.name, system.state_names), Path(args.plots) / sc.name
            )
            print(f"wrote {' and '.join(str(p) for p in paths)}")
    if args.json:
        _write_json(Path(args.json), result)
        print(f"wrote {args.json}")
    return 0


def _control_mpc(args: argparse.Namespace, model: object, system: object, lqr: object) -> int:
    """``flinn control --mpc``: the constrained-control comparison (evaluation.mpc_comparison)."""
    from .evaluation import mpc_comparison as mc

    if args.mpc is None or lqr is None or args.u_limit is None:
        raise FlinnError("--mpc HORIZON needs --lqr (the weights) and --u-limit (--x-limit too)")
    config = mc.ComparisonConfig(
        Q=lqr[0],
        R=float(np.asarray(lqr[1]).reshape(-1)[0]),
        u_limit=args.u_limit,
        horizon_s=args.mpc,
        x_limits=mc.parse_x_limits(args.x_limit, system),
        x_eq=args.x_eq,
        duration=args.duration,
        starts=args.starts,
        seed=args.seed,
    )
    comparison = mc.compare_mpc(model, system, config, progress=print)
    print("\n".join(mc.comparison_lines(comparison)))
    if args.json:
        _write_json(Path(args.json), comparison.to_dict())
        print(f"wrote {args.json}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .export import export_controller, export_model_parts
    from .training import load_run

    _check_out(args, args.out, "--out", {"the model": args.model})
    model = load_run(args.model).model.eval()
    dither = _dither_path(args, int(model.m), float(model.dt))
    if args.what == "model":
        path = export_model_parts(model, args.format, args.out)
        print(f"wrote {path}: phi, phi_inverse, alpha, beta, A, B of {args.model}")
        return 0
    if args.poles is None and args.lqr is None:
        raise FlinnError("a controller needs a design: give --poles (1/s) or --lqr")
    options: dict = {"x_eq": args.x_eq, "u_limit": args.u_limit}
    options.update(_export_outputs(model, args.outputs))
    if args.poles is not None:
        options["poles_per_second"] = _stable_poles(args.poles)
    else:
        options["lqr"] = _export_lqr(model, args.lqr)
    ctrl = model.controller(**options)
    path = export_controller(ctrl, args.format, args.out)
    if dither is not None:
        _write_dither(args, dither, ctrl.dt, int(model.m))
    if model.m > 1:
        lo, hi = (", ".join(f"{v:.4g}" for v in np.ravel(b)) for b in ctrl.u_bounds)
        print(
            f"wrote {path}: u ({model.m} inputs) from x at dt = {ctrl.dt:g} s, x_eq = "
            f"{ctrl.x_eq.tolist()}, u from ({lo}) to ({hi}), outputs {ctrl.outputs}, "
            f"integrators {'on' if ctrl.integral else 'off'}"
        )
    else:
        lo, hi = ctrl.u_bounds
        print(
            f"wrote {path}: u from x at dt = {ctrl.dt:g} s, x_eq = {ctrl.x_eq.tolist()}, "
            f"u in [{lo:.4g}, {hi:.4g}], integrator {'on' if ctrl.integral else 'off'}"
        )
    print(f"  poles: {_poles_both(ctrl.describe())}")
    return 0


def _dither_path(args: argparse.Namespace, m: int, dt: float) -> Path | None:
    """Where ``flinn export --dither-rms`` writes the schedule (refused before any work if
    it exists, with ``--what model``, or with another count of rms values than 1 or m)."""
    if args.dither_rms is None:
        return None
    if args.what != "controller":
        raise FlinnError("--dither-rms goes with a controller, not --what model")
    if len(args.dither_rms) not in (1, m):
        counts = "1 value" if m == 1 else f"1 or {m} values"
        raise FlinnError(f"--dither-rms: give {counts}, got {len(args.dither_rms)}")
    from .simulate import sampling_periods

    try:
        sampling_periods(args.dither_duration, dt)
    except FlinnError as exc:
        raise FlinnError(f"--dither-duration: {exc}") from None
    path = Path(args.out).with_suffix(".dither.csv")
    _check_out(args, str(path), "the dither schedule", {"the model": args.model})
    return path


def _write_dither(args: argparse.Namespace, path: Path, dt: float, m: int) -> None:
    from .dither import write_dither_csv

    rms = args.dither_rms[0] if len(args.dither_rms) == 1 else args.dither_rms
    write_dither_csv(path, dt, args.dither_duration, rms, m, args.dither_seed, args.dither_runs)
    print(
        f"wrote {path}: {args.dither_runs} runs of {args.dither_duration:g} s of dither; at "
        "sample k apply u = clip(controller u + d, its bounds), log trajectory,t,<states>,u "
        f"to a CSV and fine-tune with: flinn train --init {args.model} --data LOG.csv"
    )


def _stable_poles(poles: list[float]) -> list[float]:
    """``--poles`` (continuous time, 1/s), refused unless every one is negative."""
    if not all(p < 0 for p in poles):
        shown = ", ".join(f"{p:g}" for p in poles)
        raise FlinnError(
            f"--poles are continuous-time poles in 1/s and must be negative, got {shown}"
        )
    return poles


def _export_outputs(model, outputs: list[int] | None) -> dict:  # noqa: ANN001
    """The controller option for ``flinn export --outputs``: ``outputs`` (m >= 2 inputs) or
    ``output`` (one input)."""
    if outputs is None:
        return {}
    if model.m > 1:
        return {"outputs": tuple(outputs)}
    if len(outputs) != 1:
        raise FlinnError(f"--outputs: the model has 1 input, give one state index, got {outputs}")
    return {"output": outputs[0]}


def _export_lqr(model, weights: list[float]) -> tuple:  # noqa: ANN001
    """``(Q, R)`` from ``flinn export --lqr``: n entries of Q, then one R (or m, one each)."""
    n, m = model.n, model.m
    if m > 1 and len(weights) == n + m:
        return np.diag(weights[:n]), np.asarray(weights[n:])
    if len(weights) != n + 1:
        extra = f" (or {n + m}, one R per input)" if m > 1 else ""
        raise FlinnError(
            f"--lqr needs {n} diagonal entries of Q and one R ({n + 1} numbers{extra}), "
            f"got {len(weights)}"
        )
    return np.diag(weights[:-1]), weights[-1]


def _load_plant(args: argparse.Namespace, model):  # noqa: ANN001, ANN202
    """The built-in ``--system`` or the ``--plant SPEC`` to run ``model`` on, refusing one
    with another number of inputs or states (one line)."""
    from .plants import plant_from_spec, require_dimensions

    if args.plant is None:
        system = _load_system(args.system)
        _require_matching_system(model, system)
        return system
    plant = plant_from_spec(args.plant, dt=float(model.dt), seed=getattr(args, "seed", 0) or 0)
    require_dimensions(plant, int(model.n), int(getattr(model, "m", 1)))
    return plant


def _require_matching_system(model, system) -> int:  # noqa: ANN001
    """The number of inputs, refusing a model and a system that differ in it or in the
    number of states (one line)."""
    from .systems import is_multi_input

    inputs = system.m if is_multi_input(system) else 1
    label = getattr(system, "name", "") or type(system).__name__
    if int(getattr(model, "m", 1)) != inputs:
        raise FlinnError(f"the model has {getattr(model, 'm', 1)} inputs but {label} has {inputs}")
    if int(model.n) != int(system.n):
        raise FlinnError(f"the model has {model.n} states but {label} has {system.n}")
    return inputs


def _show_poles(poles: list, digits: int = 3) -> str:
    """``[[re, im], ...]`` as ``-3, -4, -1+2j``."""
    return ", ".join(
        f"{re:.{digits}g}" if abs(im) < 1e-9 else f"{re:.{digits}g}{im:+.{digits}g}j"
        for re, im in poles
    )


def _poles_both(design: dict) -> str:
    """A design's poles both ways: continuous (1/s) and discrete (at the design's dt), in
    the same order, fastest first."""
    pairs = sorted(
        zip(design["poles_continuous"], design["poles"], strict=True), key=lambda p: p[0][0]
    )
    continuous = _show_poles([c for c, _ in pairs])
    discrete = _show_poles([d for _, d in pairs], digits=6)
    return f"{continuous} 1/s (discrete {discrete} at dt = {design['dt']:g} s)"


def _poles_line(design: dict) -> str:
    """Designed poles, continuous (1/s) and discrete, and the continuous poles on the plant,
    of one design, for the terminal."""
    plant = design["poles_on_plant"]
    on_plant = plant if isinstance(plant, str) else _show_poles(plant)
    return f"designed {_poles_both(design)}; on the plant {on_plant}"


def _control_line(m: dict) -> str:
    def num(v: float | None, fmt: str) -> str:
        return "never" if v is None else format(v, fmt)

    line = (
        f"settled {m['settled_fraction']:.0%}, settling median "
        f"{num(m['settling_time_median_s'], '.3g')} s / max {num(m['settling_time_max_s'], '.3g')}"
        f" s, offset {num(m['offset_max'], '.2g')} box, peak |u| {num(m['peak_u_max'], '.3g')}"
    )
    if "rms_tracking_median" in m:
        line += f", RMS tracking {num(m['rms_tracking_median'], '.3g')}"
    return line


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (0 ok, 2 a user error, 130 interrupted)."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    from .runtime import set_threads

    try:
        set_threads(getattr(args, "threads", None))
        return args.handler(args)
    except FlinnError as exc:
        return _user_error(str(exc))
    except OSError as exc:
        # A full disk, a file-size limit, a missing or unreadable file: the user's to fix.
        return _user_error(_os_error_line(exc))
    except KeyboardInterrupt:
        print("flinn: interrupted", file=sys.stderr)
        return 130


def _user_error(message: str) -> int:
    """Print a user's mistake as one line on stderr; the exit code for it (2)."""
    line = " ".join(message.split()) or "unknown error"
    print(f"flinn: error: {line}", file=sys.stderr)
    return 2


def _os_error_line(exc: OSError) -> str:
    """``cannot write runs/x/last.safetensors: No space left on device`` and the like."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is None:
        return reason
    return f"{exc.filename}: {reason}"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
