"""``flinn export``: write a controller or the model's parts for a target (ONNX, TorchScript,
numpy, C), and with ``--dither-rms`` the dither schedule of identification for control."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..errors import FlinnError
from .design import lqr_weights, poles_both, stable_poles
from .options import (
    add_design,
    add_model,
    add_u_limit,
    finish_parser,
    positive_float,
    positive_int,
    seed,
    u_limit_for,
)
from .output import check_out
from .train_control import say_which_model

__all__ = ["add_parser", "run"]

_DESCRIPTION = (
    "Write a learned model's controller (regulation to --x-eq) or its parts. "
    "The controller is a pure function (x, q) -> (u, q_next, x_outside, u_outside, "
    "saturated): feed q_next back as q at the next sample, starting from zeros. One "
    "input: x (B, n), q (B,) -> u (B,), q_next (B,), x_outside (B, n), u_outside (B,), "
    "saturated (B,). m >= 2 inputs: q (B, m), one integrator per output, and u, q_next, "
    "u_outside, saturated (B, m). --what model: (x, z) -> phi(x), phi_inverse(z), "
    "alpha(x) (B,) or (B, m), beta(x) (B,) or (B, m, m), A (n, n), B (n, m)."
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``export`` to the subcommands."""
    p = sub.add_parser(
        "export",
        help="write a controller or the model's parts for a target",
        description=_DESCRIPTION,
    )
    add_model(p)
    p.add_argument("--format", required=True, choices=["onnx", "torchscript", "numpy", "c"])
    p.add_argument("--out", required=True, help="file to write (.onnx, .pt, .npz, .c)")
    p.add_argument(
        "--what",
        choices=["controller", "model"],
        default="controller",
        help="controller: u from x (default); model: phi, phi_inverse, alpha, beta, A, B",
    )
    _add_design_options(p)
    _add_dither_options(p)
    finish_parser(p, run, force=True)


def _add_design_options(p: argparse.ArgumentParser) -> None:
    """The controller's design: ``--poles`` or ``--lqr``, ``--x-eq``, ``--outputs``,
    ``--u-limit``."""
    add_design(
        p,
        "n continuous-time poles, 1/s",
        "n diagonal entries of Q, then R (m >= 2 inputs: one R, or one per input)",
        "equilibrium to hold",
    )
    p.add_argument(
        "--outputs",
        type=int,
        nargs="+",
        metavar="I",
        help="state index of each integrated output, one per input (default: the outputs "
        "the model recorded in training, e.g. a two-link arm's joint angles 0 1, else the "
        "first state of each chain; 0 for one input)",
    )
    add_u_limit(p)


def _add_dither_options(p: argparse.ArgumentParser) -> None:
    """``--dither-rms`` and the schedule's ``--dither-duration``, ``-runs``, ``-seed``."""
    p.add_argument(
        "--dither-rms",
        type=positive_float,
        nargs="+",
        metavar="RMS",
        help="also write OUT's name + .dither.csv: the dither of identification for control "
        "(rms in input units, one or one per input) to add to u on a plant flinn cannot run",
    )
    p.add_argument(
        "--dither-duration", type=positive_float, default=2.0, help="seconds per run (2)"
    )
    p.add_argument("--dither-runs", type=positive_int, default=10, help="runs of dither (10)")
    p.add_argument("--dither-seed", type=seed, default=0, help="seed of the dither (0)")


def run(args: argparse.Namespace) -> int:
    """Write the controller (or ``--what model``: the parts) in ``--format`` to ``--out``."""
    from ..export import export_controller, export_model_parts
    from ..training import load_run

    check_out(args, args.out, "--out", {"the model": args.model})
    loaded = load_run(args.model)
    model = loaded.model.eval()
    dither = _dither_path(args, int(model.m), float(model.dt))
    if args.what == "model":
        path = export_model_parts(model, args.format, args.out)
        print(f"wrote {path}: phi, phi_inverse, alpha, beta, A, B of {args.model}")
        return 0
    if args.poles is None and args.lqr is None:
        raise FlinnError("a controller needs a design: give --poles (1/s) or --lqr")
    options: dict = {"x_eq": args.x_eq, "u_limit": u_limit_for(args.u_limit, int(model.m))}
    options.update(_export_outputs(model, args.outputs))
    if args.poles is not None:
        options["poles_per_second"] = stable_poles(args.poles)
    else:
        options["lqr"] = lqr_weights(args.lqr, model.n, model.m)
    say_which_model(model, args.model)
    ctrl = model.controller(**options)
    if args.x_eq is not None:
        for note in _steady_state_notes(model, ctrl, loaded.info):
            print(f"note: {note}")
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
        names = loaded.info.get("state_names") or [f"x{i + 1}" for i in range(model.n)]
        print(
            f"wrote {path}: u from x at dt = {ctrl.dt:g} s, x_eq = {ctrl.x_eq.tolist()}, "
            f"u in [{lo:.4g}, {hi:.4g}], "
            + (f"integrator on {names[ctrl.outputs[0]]}" if ctrl.integral else "integrator off")
        )
    print(f"  poles: {poles_both(ctrl.describe())}")
    return 0


def _steady_state_notes(model: object, ctrl: object, info: dict) -> list[str]:
    """Where ``--x-eq`` is no steady state of the model the controller runs on, the state
    it holds with the same outputs (:func:`~flinn.evaluation.plant_targets.steady_state_note`,
    against the model's training box)."""
    from ..evaluation.plant_targets import steady_state_note
    from ..feedback import TrustRegion
    from ..feedback.learned_maps import controlling_model

    runs_on = controlling_model(model)
    region = TrustRegion.of_model(runs_on)
    if not region.known:
        return []
    names = info.get("state_names") or [f"x{i + 1}" for i in range(int(runs_on.n))]
    width = np.asarray(region.x_max) - np.asarray(region.x_min)
    return steady_state_note(runs_on, ctrl.x_eq, ctrl.outputs, width, names)  # type: ignore[attr-defined]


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
    from ..simulate import sampling_periods

    try:
        sampling_periods(args.dither_duration, dt)
    except FlinnError as exc:
        raise FlinnError(f"--dither-duration: {exc}") from None
    path = Path(args.out).with_suffix(".dither.csv")
    check_out(args, str(path), "the dither schedule", {"the model": args.model})
    return path


def _write_dither(args: argparse.Namespace, path: Path, dt: float, m: int) -> None:
    from ..dither import write_dither_csv

    rms = args.dither_rms[0] if len(args.dither_rms) == 1 else args.dither_rms
    write_dither_csv(path, dt, args.dither_duration, rms, m, args.dither_seed, args.dither_runs)
    print(
        f"wrote {path}: {args.dither_runs} runs of {args.dither_duration:g} s of dither; at "
        "sample k apply u = clip(controller u + d, its bounds), log trajectory,t,<states>,u "
        f"to a CSV and fine-tune with: flinn train --init {args.model} --data LOG.csv"
    )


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
