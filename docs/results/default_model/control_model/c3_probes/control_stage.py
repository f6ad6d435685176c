"""Probe: a C3 control model from a finished predictor run, with another control stage.

The stage is flinn train's default (``ControlStage.for_config``) with the one-step weight
``A5`` and loops of ``ROUND_SECONDS`` (default 2) in each identification round; the rest is
what ``flinn train --resume RUN --plant system:c3`` does (``flinn.cli.train_control``).

Run from the repository root, one torch thread:

    PYTHONPATH=src python docs/results/default_model/control_model/c3_probes/control_stage.py \
        PREDICTOR_RUN OUT A5 [ROUND_SECONDS]

It copies PREDICTOR_RUN to OUT (without its control model) and trains OUT's control model.
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
from pathlib import Path

import torch

from flinn.data import Dataset
from flinn.evaluation.control_model import ControlStage, train_control_model
from flinn.plants import plant_from_spec
from flinn.training import RunFolder, load_run
from flinn.training.config import load_config
from flinn.training.problem import paper_state_weights


def main(source: Path, out: Path, a5: float, seconds: float) -> None:
    """Copy ``source`` to ``out`` and train its control model with the probed stage."""
    shutil.copytree(source, out, ignore=shutil.ignore_patterns("control", "*_loop.json"))
    folder = RunFolder(out)
    config = load_config(folder.config).replace(strategy="joint")
    predictor = load_run(out).model
    predictor.eval()
    plant = plant_from_spec("system:c3", dt=float(predictor.dt), seed=0)
    stage = ControlStage.for_config(config, "c3")
    stage = dataclasses.replace(stage, a5=a5, duration=seconds)
    print(stage, flush=True)
    options = {"device": "cpu", "default_state_weights": paper_state_weights(plant.system)}
    data = Dataset.load(folder.control_training_data())
    with folder.hold(new=False):
        train_control_model(
            out, predictor, data, plant, config, stage, system="c3", train_options=options
        )


if __name__ == "__main__":
    torch.set_num_threads(1)
    seconds = float(sys.argv[4]) if len(sys.argv) > 4 else 2.0
    main(Path(sys.argv[1]), Path(sys.argv[2]), float(sys.argv[3]), seconds)
