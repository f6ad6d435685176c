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

__all__ = ["CONTROL_A5", "ROUND_LEARNING_RATE", "control_study"]

#: The one-step weight of the model trained for control, as in docs/recipes/control.toml
#: (docs/closed_loop_notes.md, section 9).
CONTROL_A5 = 0.01
#: Adam's rate when the identification round fine-tunes the control model.
ROUND_LEARNING_RATE = 5e-4
#: Seed of the round's starts and dither (anything other than the benchmark's starts).
ROUND_SEED = 1


def control_study(ctx: StudyContext, main_model: FLNet, train: Dataset) -> dict[str, Any]:
    """The ``control`` block of metrics.json: ``run_control_benchmark`` on the main model
    (the paper's loss) and on a model trained with the one-step term ``a5`` and then one
    identification-for-control round (its last checkpoint)."""
    budget, system = ctx.budget, ctx.system
    config = BenchmarkConfig(starts=budget.control_starts, duration=budget.control_duration)
    outputs = getattr(system, "output_states", ()) or (0,)
    out: dict[str, Any] = {
        "starts": config.starts,
        "duration_s": config.duration,
        # The states the learned controllers integrate (one per input).
        "outputs": [ctx.state_names[i] for i in outputs],
    }
    ctx.say(f"[{system.name}] closed-loop benchmark of the main model")
    out["paper_loss"] = _benchmark(ctx, main_model, config, "control_paper_loss")
    loss = LossWeights(a5=CONTROL_A5)
    first = ctx.train(
        "control", train, ctx.config(budget.control_minutes, budget.control_epochs, loss=loss)
    )
    value = _first_output_value(system.name)
    targets = [0.0, value / 2, -value / 2, value, -value]
    ctx.say(
        f"[{system.name}] identification round: closed-loop logs at {out['outputs'][0]} = {targets}"
    )
    training: dict[str, Any] = {
        "a5": CONTROL_A5,
        "minutes": budget.control_minutes,
        "round_minutes": budget.round_minutes,
        "epochs": budget.control_epochs,  # None: the minutes were the budget
        "round_epochs": budget.round_epochs,
        "round_targets_x1": targets,  # of the first output (x1 for one input)
        "round_duration_s": budget.round_duration,
        "round_learning_rate": ROUND_LEARNING_RATE,
    }
    try:
        logs = identification_data(
            first.model,
            system,
            targets,
            runs=budget.round_runs,
            duration=budget.round_duration,
            seed=ROUND_SEED,
        )
    except ControlError as exc:  # every loop of the first model blew up: report it as is
        ctx.say(f"[{system.name}] identification round skipped: {exc}")
        model, training["round_runs"], training["round_skipped"] = first.model, 0, str(exc)
    else:
        tuned = ctx.train(
            "control-round1",
            train.concatenate(logs),
            ctx.config(
                budget.round_minutes,
                budget.round_epochs,
                loss=loss,
                learning_rate=ROUND_LEARNING_RATE,
            ),
            init=first.model,
        )
        # The round does not lower the open-loop validation error, so "best" would be the
        # model before it: the loop is judged on the last checkpoint.
        model = load_run(RunFolder(tuned.run_dir).root, which="last").model
        training["round_runs"] = logs.num_trajectories
    ctx.say(f"[{system.name}] closed-loop benchmark of the control model")
    out["control"] = _benchmark(ctx, model, config, "control_trained")
    out["control"]["training"] = training
    return out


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
