"""The closed-loop benchmark (beyond the paper): the paper-loss model and one trained for
control, each against the analytic feedback linearizations, on the true system."""

from __future__ import annotations

from typing import Any

from ..data import Dataset
from ..errors import ControlError
from ..evaluation.control_benchmark import BenchmarkConfig, run_control_benchmark
from ..evaluation.control_plots import plot_benchmark
from ..evaluation.control_targets import EQUILIBRIUM_OUTPUT, EQUILIBRIUM_OUTPUTS
from ..evaluation.identification import identification_data
from ..evaluation.plots import save_figure
from ..losses import LossWeights
from ..models import FLNet
from ..training import RunFolder, load_run
from .context import StudyContext

__all__ = [
    "CONTROL_A5",
    "DEFAULT_CONTROL_A5",
    "ROUND_LEARNING_RATE",
    "ROUND_START_FRACTION",
    "control_a5",
    "control_model",
    "control_model_benchmark",
    "control_settings",
    "control_study",
    "paper_loss_benchmark",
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


def control_study(ctx: StudyContext, main_model: FLNet, train: Dataset) -> dict[str, Any]:
    """The ``control`` block of metrics.json: ``run_control_benchmark`` on the main model
    (the paper's loss) and on the model of :func:`control_model`."""
    return {
        **control_settings(ctx),
        "paper_loss": paper_loss_benchmark(ctx, main_model),
        "control": control_model_benchmark(ctx, train),
    }


def control_settings(ctx: StudyContext) -> dict[str, Any]:
    """The ``control`` block's settings: starts, seconds per run, the integrated states."""
    config = _benchmark_config(ctx)
    # The outputs: the states the learned controllers integrate (one per input).
    return {"starts": config.starts, "duration_s": config.duration, "outputs": _output_names(ctx)}


def paper_loss_benchmark(ctx: StudyContext, main_model: FLNet) -> dict[str, Any]:
    """The ``control`` block's ``paper_loss`` entry: the benchmark of the main model."""
    ctx.say(f"[{ctx.system.name}] closed-loop benchmark of the main model")
    return _benchmark(ctx, main_model, _benchmark_config(ctx), "control_paper_loss")


def control_model_benchmark(ctx: StudyContext, train: Dataset) -> dict[str, Any]:
    """The ``control`` block's ``control`` entry: :func:`control_model` trained on ``train``,
    its benchmark, and the record of its training."""
    model, training = control_model(ctx, train)
    ctx.say(f"[{ctx.system.name}] closed-loop benchmark of the control model")
    out = _benchmark(ctx, model, _benchmark_config(ctx), "control_trained")
    out["training"] = training
    return out


def _benchmark_config(ctx: StudyContext) -> BenchmarkConfig:
    return BenchmarkConfig(starts=ctx.budget.control_starts, duration=ctx.budget.control_duration)


def control_model(ctx: StudyContext, train: Dataset, seed: int = 0) -> tuple[FLNet, dict[str, Any]]:
    """A model trained for control, and the record of how: the system's recipe with the
    one-step term ``a5`` (:func:`control_a5`), then one identification-for-control round
    (its own controller with dither, fine-tuned on ``train`` plus those logs), judged on the
    round's last checkpoint. ``seed``: the trainings' seed (the round's logs use
    :data:`ROUND_SEED`)."""
    budget, system = ctx.budget, ctx.system
    a5 = control_a5(system.name)
    loss = LossWeights(a5=a5)
    first = ctx.train(
        "control",
        train,
        ctx.config(budget.control_minutes, budget.control_epochs, loss=loss, seed=seed),
    )
    value = _first_output_value(system.name)
    targets = [0.0, value / 2, -value / 2, value, -value]
    ctx.say(
        f"[{system.name}] identification round: closed-loop logs at {_output_names(ctx)[0]} = "
        f"{targets}"
    )
    training: dict[str, Any] = {
        "a5": a5,
        "seed": seed,
        "minutes": budget.control_minutes,
        "round_minutes": budget.round_minutes,
        "epochs": budget.control_epochs,  # None: the minutes were the budget
        "round_epochs": budget.round_epochs,
        "round_targets_x1": targets,  # of the first output (x1 for one input)
        "round_duration_s": budget.round_duration,
        "round_learning_rate": ROUND_LEARNING_RATE,
        "round_start_fraction": ROUND_START_FRACTION,
    }
    try:
        logs = identification_data(
            first.model,
            system,
            targets,
            runs=budget.round_runs,
            duration=budget.round_duration,
            seed=ROUND_SEED,
            start_fraction=ROUND_START_FRACTION,
        )
    except ControlError as exc:  # every loop of the first model blew up: report it as is
        ctx.say(f"[{system.name}] identification round skipped: {exc}")
        training["round_runs"], training["round_skipped"] = 0, str(exc)
        return first.model, training
    tuned = ctx.train(
        "control-round1",
        train.concatenate(logs),
        ctx.config(
            budget.round_minutes,
            budget.round_epochs,
            loss=loss,
            learning_rate=ROUND_LEARNING_RATE,
            seed=seed,
        ),
        init=first.model,
    )
    training["round_runs"] = logs.num_trajectories
    # The round does not lower the open-loop validation error, so "best" would be the model
    # before it: the loop is judged on the last checkpoint.
    return load_run(RunFolder(tuned.run_dir).root, which="last").model, training


def _output_names(ctx: StudyContext) -> list[str]:
    """The states the learned controllers integrate (one per input)."""
    outputs = getattr(ctx.system, "output_states", ()) or (0,)
    return [ctx.state_names[i] for i in outputs]


def control_a5(name: str) -> float:
    """The one-step weight ``a5`` of the control study's model for system ``name``."""
    return CONTROL_A5.get(name, DEFAULT_CONTROL_A5)


def _first_output_value(name: str) -> float:
    """The benchmark's non-zero equilibrium value of the first output (x1 for one input)."""
    if name in EQUILIBRIUM_OUTPUTS:
        return float(EQUILIBRIUM_OUTPUTS[name][0])
    return float(EQUILIBRIUM_OUTPUT.get(name, 0.0))


def _benchmark(
    ctx: StudyContext, model: FLNet, config: BenchmarkConfig, key: str
) -> dict[str, Any]:
    model.eval()
    bench = run_control_benchmark(model, ctx.system, config)
    fig = plot_benchmark(bench, "origin", ctx.state_names)
    ctx.figure(key, save_figure(fig, ctx.figure_path(key)))
    return bench.to_dict()
