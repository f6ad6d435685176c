"""A run's control checkpoint: the model its controllers use, trained after the predictor.

The paper's loss gives the best open-loop predictor, but its controller does not settle C1
(docs/default_model.md): the one-step term ``a5`` and one identification round on the plant
make the loop work, at the cost of the open loop at 0.5 s. So ``flinn train`` keeps both:
the run folder's checkpoints are the predictor, and ``control/`` holds a model trained for
control (:func:`train_control_model`: the one-step term, then identification rounds), which
:meth:`~flinn.feedback.ControllableFLNet.controller` uses without being asked.
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..data import Dataset
from ..models import FLNet
from ..plants import as_plant
from ..training import TrainConfig, TrainingResult, load_run, train
from ..training.run_folder import CONTROL_FOLDER, CONTROL_RECORD, RunFolder
from .control_targets import EQUILIBRIUM_OUTPUT, EQUILIBRIUM_OUTPUTS
from .identification import identification_data
from .plant_targets import range_centre, start_box

__all__ = [
    "CONTROL_A5",
    "DEFAULT_CONTROL_A5",
    "ROUNDS",
    "ROUND_EPOCHS",
    "ROUND_LEARNING_RATE",
    "ROUND_SEED",
    "ROUND_START_FRACTION",
    "ControlStage",
    "control_a5",
    "identification_round",
    "model_round_targets",
    "round_targets",
    "train_control_model",
]

#: The one-step weight of the model trained for control, per system name, measured on the
#: tuned recipes (docs/closed_loop_notes.md, section 11): on C1, a5 = 1 took the origin's
#: settling ratio to the exact model from 1.47-1.79 (a5 = 0.01, 2 seeds) to 1.27-1.31 (3
#: seeds), as docs/recipes/control.toml sets it.
CONTROL_A5: dict[str, float] = {"c1": 1.0, "c3": 1.0}
#: Every other system's: the two-input systems' control studies were measured with it
#: (section 10), and C2's target is out of reach for any controller (section 5).
DEFAULT_CONTROL_A5 = 0.01
#: Adam's rate when the identification round fine-tunes the control model.
ROUND_LEARNING_RATE = 5e-4
#: Seed of the round's starts and dither (anything other than the benchmark's starts).
ROUND_SEED = 1
#: The round's loops start within half the box around each target: the domain the benchmark
#: starts from. On C1 (3 seeds) this took the origin's worst offset from 1.7-2.6e-3 (a
#: quarter box) to 0.6-2.1e-3 box widths (docs/closed_loop_notes.md, section 11).
ROUND_START_FRACTION = 0.5
#: The most epochs of each of the stage's fine-tunes: the control study's round at the
#: paper budget (half the C1 recipe's 52).
ROUND_EPOCHS = 26
#: Identification rounds of the control model: on C1 (seeds 0-2, docs/default_model.md) one
#: round left seed 1's origin loops at 2.1x the exact law's settling time and seed 2's
#: unsettled; a second round from the first one's model took seed 1 to 1.16x (the dropped
#: fine-tune variant, control_model/finetune_variant/).
ROUNDS = 2

Say = Callable[[str], None]


def control_a5(name: str | None) -> float:
    """The one-step weight ``a5`` of the control model for system ``name`` (None: a plant
    flinn does not know)."""
    return CONTROL_A5.get(name or "", DEFAULT_CONTROL_A5)


def round_targets(name: str | None, box_width: float, centre: float = 0.0) -> list[float]:
    """The first output's values the round regulates to: ``c``, ``c +- v/2`` and ``c +- v``,
    with ``v`` the benchmark's non-zero equilibrium of a built-in system (``c = 0``), else a
    tenth of the output's training-box width ``box_width`` around ``centre``."""
    if name in EQUILIBRIUM_OUTPUTS:
        value, centre = float(EQUILIBRIUM_OUTPUTS[name][0]), 0.0
    elif name in EQUILIBRIUM_OUTPUT:
        value, centre = float(EQUILIBRIUM_OUTPUT[name]), 0.0
    else:
        value = 0.1 * float(box_width)
    return [centre + d for d in (0.0, value / 2, -value / 2, value, -value)]


@dataclasses.dataclass(frozen=True)
class ControlStage:
    """How the control model is trained from the predictor.

    Attributes:
        a5: the one-step weight (the predictor's own ``a5`` already: the rounds start from
            the predictor).
        first_epochs: epochs of the first model, trained from new weights with ``a5`` (the
            predictor's recipe and seed otherwise) where the predictor's ``a5`` differs.
        round_epochs: epochs of the round's fine-tune on the data plus the round's logs.
        rounds: identification rounds, each from the last one's model.
        runs, duration: closed loops logged in each round, and seconds each.
        targets: values of the first output the round regulates to (None: ``round_targets``).
    """

    a5: float
    first_epochs: int
    round_epochs: int
    rounds: int = ROUNDS
    runs: int = 40
    duration: float = 2.0
    targets: Sequence[float] | None = None

    @classmethod
    def for_config(cls, config: TrainConfig, system: str | None) -> ControlStage:
        """The default stage after a predictor trained with ``config``: the system's
        :func:`control_a5`, a first model of the predictor's epochs, and rounds of half of
        them, at most :data:`ROUND_EPOCHS`."""
        half = min(ROUND_EPOCHS, max(1, round(config.epochs / 2)))
        return cls(a5=control_a5(system), first_epochs=config.epochs, round_epochs=half)


def identification_round(
    model: FLNet,
    data: Dataset,
    plant: Any,
    config: TrainConfig,
    run_dir: Path,
    targets: Sequence[float],
    *,
    runs: int = 40,
    duration: float = 2.0,
    seed: int = ROUND_SEED,
    train_options: dict[str, Any] | None = None,
) -> tuple[TrainingResult, Dataset]:
    """One identification-for-control round: ``model``'s own controller with dither on
    ``plant`` (:func:`~flinn.evaluation.identification.identification_data`, loops from half
    the box around each of ``targets``), then ``config`` fine-tuned from ``model`` at
    :data:`ROUND_LEARNING_RATE` on ``data`` plus those logs, into ``run_dir``. Returns the
    training and the logs (``seed``: their starts and dither). Raises
    :class:`~flinn.errors.ControlError` if every loop blew up."""
    logs = identification_data(
        model,
        plant,
        targets,
        runs=runs,
        duration=duration,
        seed=seed,
        start_fraction=ROUND_START_FRACTION,
    )
    tuned = train(
        data.concatenate(logs),
        config.replace(learning_rate=ROUND_LEARNING_RATE),
        run_dir,
        init=model,
        **(train_options or {}),
    )
    return tuned, logs


def train_control_model(
    root: str | Path,
    predictor: FLNet,
    data: Dataset,
    plant: Any,
    config: TrainConfig,
    stage: ControlStage,
    *,
    system: str | None = None,
    log: Say = print,
    train_options: dict[str, Any] | None = None,
) -> FLNet:
    """Train the control checkpoint of the run folder ``root`` into ``root/control/``.

    From ``predictor`` (trained on ``data`` with ``config``), or where ``config``'s one-step
    weight is not ``stage.a5``, from a first model trained on ``data`` with ``config`` and
    that weight (on C1 seed 2 a fine-tune of the predictor with it did not settle a single
    loop even after two rounds: docs/default_model.md), then ``stage.rounds``
    :func:`identification_round` s on ``plant`` (a built-in system or any
    :class:`~flinn.plants.Plant` at the model's dt), each from the last one's last
    checkpoint, on ``data`` plus its own logs (seeds ``ROUND_SEED``, ``ROUND_SEED + 1``,
    ...). ``control/control.json`` names the checkpoint (the last round's last: a round
    does not lower the open-loop validation error, so its best would be the model before
    it) and how it was made; it is written last, so a stage that stopped leaves no control
    model. Returns the control model.
    """
    folder = Path(root) / CONTROL_FOLDER
    if folder.exists():  # an earlier stage that did not finish: start it again
        shutil.rmtree(folder)
    options = dict(train_options or {})
    loss = dataclasses.replace(config.loss, a5=stage.a5)
    model, record = predictor, {"a5": stage.a5, "first_epochs": 0}
    if config.loss.a5 != stage.a5:
        log(f"control model: training with a5 = {stage.a5:g} for {stage.first_epochs} epochs")
        first = train(
            data,
            config.replace(loss=loss, epochs=stage.first_epochs),
            folder / "first",
            **options,
        )
        _check_finished(first)
        model, record["first_epochs"] = first.model, stage.first_epochs
    targets = (
        model_round_targets(model, system, plant) if stage.targets is None else list(stage.targets)
    )
    runs = []
    for k in range(1, stage.rounds + 1):
        log(
            f"control model: identification round {k} of {stage.rounds} on the plant, "
            f"{stage.runs} loops of {stage.duration:g} s at the first output = "
            f"{[round(t, 4) for t in targets]}"
        )
        tuned, logs = identification_round(
            model,
            data,
            plant,
            config.replace(loss=loss, epochs=stage.round_epochs),
            folder / f"round{k}",
            targets,
            runs=stage.runs,
            duration=stage.duration,
            seed=ROUND_SEED + k - 1,
            train_options=options,
        )
        _check_finished(tuned)
        RunFolder(folder).write(folder / f"round{k}-logs.npz", logs.save)
        runs.append(logs.num_trajectories)
        model = load_run(folder / f"round{k}", which="last").model
    record.update(
        checkpoint=f"round{stage.rounds}/last.safetensors",
        rounds=stage.rounds,
        round_epochs=stage.round_epochs,
        round_runs=runs,
        round_duration_s=stage.duration,
        round_targets=targets,
        round_learning_rate=ROUND_LEARNING_RATE,
        round_start_fraction=ROUND_START_FRACTION,
        round_seeds=[ROUND_SEED + k for k in range(stage.rounds)],
    )
    RunFolder(folder).write_json(folder / CONTROL_RECORD, record)
    return model


def model_round_targets(model: FLNet, system: str | None, plant: Any = None) -> list[float]:
    """:func:`round_targets` for ``model``'s first output (its width in the training box),
    on a plant flinn does not know centred on 0 where the output's range (``plant``'s start
    box) holds 0, else on the range's middle (a level or a temperature, say)."""
    outputs = model.config.outputs
    first = int(outputs[0]) if outputs else 0
    low, high = model.training_domain()[:2]
    centre = 0.0
    if system is None and plant is not None:
        lo, hi = (float(b[first]) for b in start_box(as_plant(plant, model.dt), model))
        centre = range_centre(lo, hi)
    return round_targets(system, float(high[first] - low[first]), centre)


def _check_finished(result: TrainingResult) -> None:
    """Stop the stage where its training was interrupted (no control model is written)."""
    if result.stopped == "interrupted":
        raise KeyboardInterrupt
