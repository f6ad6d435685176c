"""``flinn control``: closed-loop benchmark of the learned controller against the analytic
ones, or with ``--mpc`` the constrained-control comparison."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

import numpy as np

from ..errors import FlinnError
from .design import lqr_weights, poles_line, stable_poles
from .options import (
    add_design,
    add_model,
    add_plant,
    add_u_limit,
    finish_parser,
    positive_float,
    positive_int,
    seed,
    u_limit_for,
)
from .output import check_out, write_json
from .system_choice import load_plant
from .train_control import say_which_model

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``control`` to the subcommands."""
    p = sub.add_parser("control", help="closed-loop benchmark: learned vs analytic controllers")
    add_model(p)
    add_plant(p, "the true system to run the loops on")
    add_design(
        p,
        "n continuous-time poles, 1/s (default: per system); the learned controller "
        "adds its integrator pole",
        "LQR weights: n diagonal entries of Q (on x - x_eq) then R (on u - u_eq)",
        "non-zero equilibrium",
    )
    p.add_argument("--duration", type=positive_float, default=5.0, help="seconds (default 5)")
    p.add_argument("--starts", type=positive_int, default=20, help="initial states (20)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the initial states")
    add_u_limit(p)
    p.add_argument("--no-tracking", action="store_true", help="skip the tracking scenario")
    p.add_argument(
        "--no-sindyc-fl",
        action="store_true",
        help="skip the sindyc-fl row (the feedback linearization of a SINDYc model fitted on "
        "the run's training data; shown by default when pysindy and the data are there)",
    )
    _add_mpc_options(p)
    p.add_argument("--json", help="write the results as JSON to this file")
    p.add_argument("--plots", help="folder for the learned-vs-analytic trace figures")
    finish_parser(p, run, force=True)


def _add_mpc_options(p: argparse.ArgumentParser) -> None:
    """``--mpc HORIZON`` and its ``--x-limit`` state limits."""
    p.add_argument(
        "--mpc",
        type=positive_float,
        metavar="HORIZON",
        help="instead: constrained MPC with this horizon (s, 20 moves) against the true "
        "model's nonlinear MPC, Koopman MPC on the EDMDc peer (fit on the run's training "
        "data) and the saturated linear law (needs --lqr and --u-limit); on a --plant "
        "without a known model there is no nonlinear MPC, and the cost weighs u against "
        "the learned model's steady input",
    )
    p.add_argument(
        "--no-koopman",
        action="store_true",
        help="with --mpc: skip Koopman MPC (fitting its EDMDc peer can take minutes)",
    )
    p.add_argument(
        "--x-limit",
        nargs="+",
        action="append",
        metavar="ARG",
        help="with --mpc: a state limit, STATE L (|x| <= L) or STATE LO HI, e.g. "
        "--x-limit x2 3 (repeat per state)",
    )
    p.add_argument(
        "--mpc-hold",
        choices=("u", "v"),
        default="v",
        help="with --mpc: what the learned MPC holds between its solves: v (default: the "
        "move its prediction holds, u = sat(alpha(x) + beta(x) v) every sample; on C3 with "
        "|x4| <= 10 it keeps the speed limit that holding u overshoots, docs/mpc_notes.md) "
        "or u (the input, the default until 2026-12-21)",
    )
    p.add_argument(
        "--mpc-input-model",
        choices=("tangent", "frozen"),
        default="tangent",
        help="with --mpc: how the QP predicts u = alpha(x) + beta(x) v along the horizon: "
        "tangent (default: alpha and beta linearised in x on the predicted states, the "
        "Gauss-Newton model of the cost; on the arm's exact linearization 1.02x the "
        "nonlinear MPC's cost, docs/mpc_notes.md) or frozen (alpha and beta held at the "
        "predicted states, the default until 2026-12-21: 1.30x there)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the scenarios' loops, print one line per controller (and write the figures and
    ``--json``)."""
    from ..evaluation.control_benchmark import BenchmarkConfig, run_control_benchmark
    from ..evaluation.control_plots import plot_benchmark
    from ..evaluation.plots import save_figure
    from ..training import load_run

    check_out(args, args.json, "--json", {"the model": args.model})
    if args.plots:
        from ..output_paths import check_output_folder

        figures = [
            f"{sc}.{ext}" for sc in ("origin", "equilibrium", "tracking") for ext in ("png", "pdf")
        ]
        check_output_folder(args.plots, "--plots", figures, force=args.force)
    model = load_run(args.model).model
    model.eval()
    which = say_which_model(model, args.model)
    system = load_plant(args, model)
    inputs = int(getattr(model, "m", 1))
    lqr = None if args.lqr is None else lqr_weights(args.lqr, system.n, inputs)
    if args.mpc is not None or args.x_limit:
        return _control_mpc(args, model, system, lqr)
    config = BenchmarkConfig(
        poles=None if args.poles is None else stable_poles(args.poles),
        lqr=lqr,
        x_eq=args.x_eq,
        duration=args.duration,
        starts=args.starts,
        seed=args.seed,
        u_limit=u_limit_for(args.u_limit, inputs),
        tracking=not args.no_tracking,
    )
    fitted: list = []  # the peers' fit, once the benchmark has checked its settings
    bench = run_control_benchmark(
        model,
        system,
        config,
        progress=print,
        peer_models=None if args.no_sindyc_fl else lambda known: _peers(args, known, model, fitted),
    )
    result = bench.to_dict()
    result["learned_model"] = which  # the run's control model, or its predictor
    for peers in fitted:
        result["notes"] = [*peers.notes, *result.get("notes", [])]
        if peers.fits:
            result["peer_fits"] = peers.fits
    _print_benchmark(result)
    if args.plots:
        for sc in bench.scenarios:
            paths = save_figure(
                plot_benchmark(bench, sc.name, system.state_names), Path(args.plots) / sc.name
            )
            print(f"wrote {' and '.join(str(p) for p in paths)}")
    if args.json:
        write_json(Path(args.json), result)
        print(f"wrote {args.json}")
    return 0


def _print_benchmark(result: dict) -> None:
    """The benchmark's notes, then per scenario its target and one line per controller."""
    for note in result.get("notes", []):
        print(f"note: {note}")
    for name, entry in result["scenarios"].items():
        print(f"{name}: target {np.round(entry['x_target'], 4).tolist()}")
        for key in ("learned", "analytic_exact", "analytic_wrong", "sindyc-fl"):
            if key in entry:
                print(f"  {key:15s} {_control_line(entry[key])}")
        design = result["designs"].get(f"{name}/learned", {})
        if "poles_on_plant" in design:
            print(f"  learned loop's poles: {poles_line(design)}")


def _peers(args: argparse.Namespace, known: object, model: object, fitted: list) -> dict:
    """The data-only peers (``sindyc-fl``) fitted on ``args.model``'s training data for the
    plant ``known`` (a known model, or a plant without one), on the outputs the benchmark
    integrates: a known multi-input system's, else the learned ``model``'s; the fit (or the
    note why there is none) goes to ``fitted``."""
    from ..evaluation.control_peers import control_peers
    from ..feedback import default_outputs

    if int(getattr(known, "m", 1)) > 1 and hasattr(known, "output_states"):
        outputs = tuple(known.output_states)
    else:
        outputs = default_outputs(model)
    peers = control_peers(args.model, int(known.n), outputs, log=print)  # type: ignore[attr-defined]
    fitted.append(peers)
    return peers.models


def _control_mpc(args: argparse.Namespace, model: object, system: object, lqr: object) -> int:
    """``flinn control --mpc``: the constrained-control comparison (evaluation.mpc_comparison)."""
    from ..evaluation import mpc_comparison as mc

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
        mpc_hold=args.mpc_hold,
        mpc_input_model=args.mpc_input_model,
    )
    koopman = None if args.no_koopman else _koopman_peer(args.model, model)
    comparison = mc.compare_mpc(model, system, config, progress=print, koopman=koopman)
    print("\n".join(mc.comparison_lines(comparison)))
    if args.json:
        made = {"command": "flinn " + " ".join(shlex.quote(a) for a in args.argv)}
        if koopman is not None:
            made["koopman_peer"] = {"name": koopman.name, **koopman.hyperparameters}
        if comparison.notes:
            made["notes"] = list(comparison.notes)
        write_json(Path(args.json), {**made, **comparison.to_dict()})
        print(f"wrote {args.json}")
    return 0


def _koopman_peer(run: str, model: object) -> object:
    """The EDMDc peer of Koopman MPC, fit on the run's training data (None, with a line
    saying why, where the run names none or it is sampled at another period)."""
    from ..data import Dataset
    from ..evaluation.koopman_mpc import fit_koopman
    from ..training.run_folder import RunFolder

    own = RunFolder(Path(run)).training_data() if Path(run).is_dir() else None
    if own is None:
        print(f"skipping koopman: {run} names no training data to fit its EDMDc peer on")
        return None
    data = Dataset.load(own)
    if abs(data.dt - model.dt) > 1e-9 * model.dt:  # type: ignore[attr-defined]
        print(f"skipping koopman: {own} is sampled at {data.dt:g} s, not the model's period")
        return None
    print(f"fitting the EDMDc peer of koopman on {own} ({data.num_trajectories} trajectories)")
    return fit_koopman(data, log=print)


def _control_line(m: dict) -> str:
    """One controller's metrics of one scenario, for the terminal."""

    def num(v: float | None, fmt: str) -> str:
        return "never" if v is None else format(v, fmt)

    def seconds(v: float | None) -> str:  # "never", not "never s"
        return "never" if v is None else f"{v:.3g} s"

    line = (
        f"settled {m['settled_fraction']:.0%}, settling median "
        f"{seconds(m['settling_time_median_s'])} / max {seconds(m['settling_time_max_s'])}"
        f", offset {num(m['offset_max'], '.2g')} box, peak |u| {num(m['peak_u_max'], '.3g')}"
    )
    if "rms_tracking_median" in m:
        line += f", RMS tracking {num(m['rms_tracking_median'], '.3g')}"
    return line
