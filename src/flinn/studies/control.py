"""The closed-loop benchmark (beyond the paper): the paper-loss model and one trained for
control, each against the analytic feedback linearizations, on the true system."""

from __future__ import annotations

from typing import Any

from ..data import Dataset
from ..errors import ControlError
from ..evaluation.control_benchmark import (
    BenchmarkConfig,
    ControlBenchmark,
    run_control_benchmark,
)
from ..evaluation.control_model import (
    CONTROL_A5,
    DEFAULT_CONTROL_A5,
    ROUND_LEARNING_RATE,
    ROUND_START_FRACTION,
    control_a5,
    identification_round,
    model_round_targets,
)
from ..evaluation.control_plots import plot_benchmark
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
    "main_model_benchmark",
]


def control_settings(ctx: StudyContext) -> dict[str, Any]:
    """The ``control`` block's settings: starts, seconds per run, the integrated states (its
    ``paper_loss`` and ``control`` entries are the two benchmarks below)."""
    config = _benchmark_config(ctx)
    # The outputs: the states the learned controllers integrate (one per input).
    return {"starts": config.starts, "duration_s": config.duration, "outputs": _output_names(ctx)}


def main_model_benchmark(ctx: StudyContext, main_model: FLNet) -> ControlBenchmark:
    """The benchmark of the main model (its ``to_dict()`` is the ``paper_loss`` entry), and
    its figure."""
    ctx.say(f"[{ctx.system.name}] closed-loop benchmark of the main model")
    return _benchmark(ctx, main_model, "control_paper_loss")


def control_model_benchmark(
    ctx: StudyContext,
    trained: tuple[FLNet, dict[str, Any]],
    reuse: ControlBenchmark | None = None,
) -> dict[str, Any]:
    """The ``control`` block's ``control`` entry: the benchmark of the model of
    :func:`control_model` (``trained``: its model and record), with the record of its
    training. ``reuse``: the main model's benchmark, whose analytic loops are taken where
    they would run the same (see ``run_control_benchmark``)."""
    model, training = trained
    ctx.say(f"[{ctx.system.name}] closed-loop benchmark of the control model")
    out = _benchmark(ctx, model, "control_trained", reuse).to_dict()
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
    targets = model_round_targets(first.model, system.name)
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
    ctx.say(f"[{system.name}] training 'control-round1' ({budget.round_epochs} epochs at most)")
    try:
        tuned, logs = identification_round(
            first.model,
            train,
            system,
            ctx.config(budget.round_minutes, budget.round_epochs, loss=loss, seed=seed),
            ctx.out / "runs" / "control-round1",
            targets,
            runs=budget.round_runs,
            duration=budget.round_duration,
            train_options=ctx.train_options(),
        )
    except ControlError as exc:  # every loop of the first model blew up: report it as is
        ctx.say(f"[{system.name}] identification round skipped: {exc}")
        training["round_runs"], training["round_skipped"] = 0, str(exc)
        return first.model, training
    training["round_runs"] = logs.num_trajectories
    # The round does not lower the open-loop validation error, so "best" would be the model
    # before it: the loop is judged on the last checkpoint.
    return load_run(RunFolder(tuned.run_dir).root, which="last").model, training


def _output_names(ctx: StudyContext) -> list[str]:
    """The states the learned controllers integrate (one per input)."""
    outputs = getattr(ctx.system, "output_states", ()) or (0,)
    return [ctx.state_names[i] for i in outputs]


def _benchmark(
    ctx: StudyContext, model: FLNet, key: str, reuse: ControlBenchmark | None = None
) -> ControlBenchmark:
    model.eval()
    bench = run_control_benchmark(model, ctx.system, _benchmark_config(ctx), reuse=reuse)
    fig = plot_benchmark(bench, "origin", ctx.state_names)
    ctx.figure(key, save_figure(fig, ctx.figure_path(key)))
    return bench
