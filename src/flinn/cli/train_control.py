"""``flinn train``'s second stage: the run's control model, where a plant is at hand.

After the predictor, ``flinn train`` trains a control model with the one-step term and two
identification rounds on the plant (:func:`flinn.evaluation.control_model.train_control_model`):
the built-in ``--system``, or ``--plant SPEC``. The run's ``source.json`` records the plant as
``control_plant``, so ``--resume`` finishes the stage too. Logs alone (``--data`` without
either) give no plant to run, so there the controllers use the predictor.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..errors import FlinnError

__all__ = [
    "add_arguments",
    "control_plant",
    "record_control_plant",
    "say_which_model",
    "train_control_stage",
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--plant SPEC`` and ``--no-control-model``."""
    p.add_argument(
        "--plant",
        metavar="SPEC",
        help="the plant to run the control model's identification rounds on (default: the "
        "built-in --system): gymnasium:ENV_ID, path/to/file.py:NAME or system:NAME; with "
        "--resume, a run that has no control model gets one",
    )
    p.add_argument(
        "--no-control-model",
        action="store_true",
        help="train the predictor only (default, with --system or --plant: also a control "
        "model, trained with the one-step term and two identification rounds on the plant, "
        "that the run's controllers use)",
    )


def control_plant(args: argparse.Namespace) -> str | None:
    """The plant spec a new run's control model is trained on (None: no control model)."""
    if args.no_control_model or args.init:
        return None
    if args.plant is not None:
        return str(args.plant)
    return f"system:{args.system}" if args.system else None


def record_control_plant(run_dir: Path, spec: str) -> None:
    """Record ``spec`` as the plant of ``run_dir``'s control model (``--resume --plant``),
    unless the run has a control model already."""
    from ..training import RunFolder
    from ..training.loading import control_checkpoint

    if control_checkpoint(run_dir) is not None:
        print(f"{run_dir} has a control model already: delete {run_dir / 'control'} for another")
        return
    folder = RunFolder(run_dir)
    with folder.hold(new=False):
        folder.write_json(folder.source, {**folder.read_source(), "control_plant": spec})


def train_control_stage(args: argparse.Namespace, run_dir: Path) -> int:
    """Train the control model of the finished run ``run_dir`` on the plant its
    ``source.json`` records (nothing where it records none, where ``--no-control-model``
    was given, or where a resumed run has one already); the exit code (130: interrupted)."""
    from ..training import RunFolder
    from ..training.loading import control_checkpoint

    spec = RunFolder(run_dir).read_source().get("control_plant")
    if spec is None:
        if not args.no_control_model and not args.init and not args.resume:
            print(
                "no plant to run an identification round on, so the controllers use this "
                "model (--plant SPEC trains a control model for them)"
            )
        return 0
    if args.no_control_model or control_checkpoint(run_dir) is not None:
        return 0
    try:
        _train(args, run_dir, str(spec))
    except KeyboardInterrupt:
        print(
            "the control model's training was interrupted: the controllers use the predictor "
            f"(flinn train --resume {run_dir} trains it again)"
        )
        return 130
    print(f"control model in {run_dir / 'control'}: the run's controllers use it")
    return 0


def _train(args: argparse.Namespace, run_dir: Path, spec: str) -> None:
    """Train the control model of ``run_dir`` (its config and data) on the plant ``spec``,
    holding the run's lock."""
    from ..data import Dataset
    from ..evaluation.control_model import ControlStage, train_control_model
    from ..plants import plant_from_spec, require_dimensions
    from ..training import RunFolder, load_run
    from ..training.config import load_config
    from ..training.problem import paper_state_weights

    folder = RunFolder(run_dir)
    config = load_config(folder.config).replace(strategy="joint")
    data_file = folder.control_training_data()
    if data_file is None:
        raise FlinnError(f"{run_dir}: its training data have moved, so no control model")
    predictor = load_run(run_dir).model
    predictor.eval()
    plant = plant_from_spec(spec, dt=float(predictor.dt), seed=args.seed or 0)
    require_dimensions(plant, int(predictor.n), int(predictor.m))
    kind, _, name = spec.partition(":")
    system = name if kind == "system" else None
    options = {
        "device": args.device,
        "default_state_weights": paper_state_weights(plant.system) if system else None,
    }
    with folder.hold(new=False):
        train_control_model(
            run_dir,
            predictor,
            Dataset.load(data_file),
            plant,
            config,
            ControlStage.for_config(config, system),
            system=system,
            train_options=options,
        )


def say_which_model(model: Any, run: str) -> str:
    """Print, and return, which of the run's models its controllers run on: "control" (the
    control checkpoint, see :func:`train_control_stage` and ``flinn train --init``) or
    "predictor"."""
    if model.control_model is model:
        return "predictor"
    from ..training.loading import control_checkpoint

    where = control_checkpoint(run) if Path(run).is_dir() else None
    print(f"the controller runs on the control model of {run} ({where})")
    return "control"
