"""One reproduction as tasks for :mod:`.pool`: the data, the main model and each study, with
what each one needs.

The tasks are listed in the report's order; their priorities start first, in worker processes,
the main model and what waits for it (the longest chain), then the longest studies.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from ..data import Dataset
from ..errors import FlinnError
from ..evaluation.control_benchmark import ControlBenchmark
from ..evaluation.peers import make_peer, peer_names
from ..models import FLNet
from ..training import RunFolder, TrainingResult, load_run
from .closed_loop import closed_loop_regulation_study
from .context import TEST_SEED, StudyContext
from .control import control_model, control_model_benchmark, main_model_benchmark
from .l4 import l4_study
from .long_horizon import long_horizon_study, training_data_figure
from .noise import noise_study
from .peers import PeerFits, fit_peers
from .pool import Task
from .two_stage import two_stage_study

__all__ = [
    "CONTROL_TRAINING",
    "TRAIN_SEED",
    "MainModel",
    "merge_peer_fits",
    "peer_groups",
    "study_tasks",
]

#: Seed of the paper's training set.
TRAIN_SEED = 0

TRAINING_SET, TEST_SET, MAIN = "training set", "test set", "main model"
LONG_HORIZON, REFERENCE = "long horizon", "joint reference"
CONTROL_MAIN, CONTROL_TRAINED = "control: main model", "control: control model"
#: The control model's training; "control: control model" is its benchmark.
CONTROL_TRAINING = "control: control model training"
#: The peers' tasks are named "peers: <the peers of the task>".
PEERS = "peers"


@dataclass(frozen=True)
class MainModel:
    """The main model, and its training (None: a run reused with ``--model``)."""

    model: FLNet
    result: TrainingResult | None


def study_tasks(studies: tuple[str, ...], reuse: bool) -> list[Task]:
    """The tasks of the studies named (see :data:`flinn.reproduce.STUDIES`); ``reuse``: the
    main model is a trained run (``inputs["model_run"]``), not trained here."""
    both = (TRAINING_SET, TEST_SET)
    tasks = [
        Task(TRAINING_SET, _training_set, (), 0),
        Task(TEST_SET, _test_set, (), 1),
        Task(MAIN, _reused_model) if reuse else Task(MAIN, _main_model, (TRAINING_SET,), 0),
        Task(LONG_HORIZON, _long_horizon, (MAIN, TEST_SET), 1),
    ]
    if "noise" in studies:
        tasks.append(Task("noise", _noise, (), 3))
    if "l4" in studies or "two-stage" in studies:
        tasks.append(Task(REFERENCE, _reference, (TRAINING_SET,), 3))
    if "l4" in studies:
        tasks.append(Task("l4", _l4, (*both, REFERENCE), 4))
    if "two-stage" in studies:
        tasks.append(Task("two-stage", _two_stage, (*both, REFERENCE), 4))
    if "closed-loop" in studies:
        tasks.append(Task("closed-loop", _closed_loop, (MAIN,), 1))
    if "control" in studies:
        tasks.append(Task(CONTROL_MAIN, _control_main, (MAIN,), 1))
        tasks.append(Task(CONTROL_TRAINING, _control_training, (TRAINING_SET,), 2))
        tasks.append(Task(CONTROL_TRAINED, _control_trained, (CONTROL_TRAINING, CONTROL_MAIN), 1))
    if "peers" in studies:
        tasks += [
            Task(f"{PEERS}: {', '.join(group)}", partial(_peers, names=group), both, 2)
            for group in peer_groups(peer_names())
        ]
    return tasks


def peer_groups(names: list[str]) -> list[list[str]]:
    """The peers in tasks of their own, in order: each alone, but ``sindyc-fl`` with
    ``sindyc`` (it linearizes that fit rather than fitting again)."""
    groups = [[name] for name in names if name != "sindyc-fl" or "sindyc" not in names]
    for group in groups:
        if group == ["sindyc"] and "sindyc-fl" in names:
            group.append("sindyc-fl")
    return groups


def merge_peer_fits(fits: list[PeerFits]) -> PeerFits:
    """One :class:`PeerFits` from those of :func:`peer_groups`' tasks, in the peers' order."""
    names = [name for fit in fits for name in fit.names]
    order = sorted(names, key=peer_names().index)
    results = {n: r for fit in fits for n, r in fit.results.items()}
    skipped = {n: r for fit in fits for n, r in fit.skipped.items()}
    return PeerFits(
        order,
        {n: results[n] for n in order if n in results},
        {n: skipped[n] for n in order if n in skipped},
        fits[0].training_trajectories,
        fits[0].test_trajectories,
    )


def _needs(train: Dataset | None, study: str) -> Dataset:
    if train is None:
        raise FlinnError(f"the {study} study needs the main run's training data (data.npz)")
    return train


def _training_set(ctx: StudyContext, inputs: dict[str, Any]) -> Dataset | None:
    """The paper's training set (with a reused run: its data.npz, or None), and its figure."""
    if inputs["model_run"] is not None:
        data = RunFolder(Path(inputs["model_run"])).data
        train = Dataset.load(data) if data.is_file() else None
    else:
        train = ctx.simulate(ctx.paper.trajectories, seed=TRAIN_SEED, progress=ctx.progress)
    if train is not None:
        training_data_figure(ctx, train)
    return train


def _test_set(ctx: StudyContext, inputs: dict[str, Any]) -> Dataset:
    return ctx.simulate(ctx.budget.test_trajectories, seed=TEST_SEED, progress=ctx.progress)


def _main_model(ctx: StudyContext, inputs: dict[str, Any]) -> MainModel:
    """The main model, trained on the paper's set (kept with its run, for ``--model``)."""
    train = inputs[TRAINING_SET]
    budget, name = ctx.budget, ctx.system.name
    config = ctx.config(budget.main_minutes[name], (budget.main_epochs or {}).get(name))
    result = ctx.train("main", train, config)
    train.save(RunFolder(result.run_dir).data)
    return MainModel(result.model, result)


def _reused_model(ctx: StudyContext, inputs: dict[str, Any]) -> MainModel:
    source = RunFolder(Path(inputs["model_run"]))
    ctx.say(f"[{ctx.system.name}] reusing the trained model in {source.root}")
    return MainModel(load_run(source.root).model, None)


def _long_horizon(ctx: StudyContext, inputs: dict[str, Any]) -> dict[str, Any]:
    return long_horizon_study(ctx, inputs[MAIN].model, inputs[TEST_SET], inputs["horizons"])


def _noise(ctx: StudyContext, inputs: dict[str, Any]) -> dict[str, Any]:
    return noise_study(ctx, inputs["horizons"])


def _reference(ctx: StudyContext, inputs: dict[str, Any]) -> TrainingResult:
    return ctx.reference(_needs(inputs[TRAINING_SET], "L4"))


def _l4(ctx: StudyContext, inputs: dict[str, Any]) -> dict[str, Any]:
    train, test = _needs(inputs[TRAINING_SET], "L4"), inputs[TEST_SET]
    return l4_study(ctx, train, test, inputs["horizons"], inputs[REFERENCE])


def _two_stage(ctx: StudyContext, inputs: dict[str, Any]) -> dict[str, Any]:
    train, test = _needs(inputs[TRAINING_SET], "two-stage"), inputs[TEST_SET]
    return two_stage_study(ctx, train, test, inputs["horizons"], inputs[REFERENCE])


def _closed_loop(ctx: StudyContext, inputs: dict[str, Any]) -> dict[str, Any]:
    return closed_loop_regulation_study(ctx, inputs[MAIN].model)


def _control_main(ctx: StudyContext, inputs: dict[str, Any]) -> ControlBenchmark:
    """The main model's benchmark (its ``to_dict()`` is the ``paper_loss`` entry); the
    control model's benchmark takes its analytic loops."""
    return main_model_benchmark(ctx, inputs[MAIN].model)


def _control_training(ctx: StudyContext, inputs: dict[str, Any]) -> tuple[FLNet, dict[str, Any]]:
    return control_model(ctx, _needs(inputs[TRAINING_SET], "control"))


def _control_trained(ctx: StudyContext, inputs: dict[str, Any]) -> dict[str, Any]:
    return control_model_benchmark(ctx, inputs[CONTROL_TRAINING], inputs[CONTROL_MAIN])


def _peers(ctx: StudyContext, inputs: dict[str, Any], names: list[str]) -> PeerFits:
    train = _needs(inputs[TRAINING_SET], "peers")
    keep = ctx.budget.peer_grids or {}
    options = {
        name: {"grid": [s for s in make_peer(name).candidates(train) if keep[name](s)]}
        for name in names
        if name in keep
    }
    return fit_peers(ctx, train, inputs[TEST_SET], inputs["horizons"], names, options)
