"""``flinn reproduce``: the paper's section IV-V studies for one system, into a report folder.

This module only sequences the studies of :mod:`flinn.studies` and writes the report.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch

from ._version import __version__
from .data import Dataset
from .errors import FlinnError, RunLockedError
from .evaluation.metrics import DEFAULT_HORIZONS
from .evaluation.report import write_report
from .models import FLNet
from .output_paths import is_run_folder
from .runtime import resolve_device
from .studies import (
    BUDGETS,
    TEST_SEED,
    Budget,
    StudyContext,
    closed_loop_regulation_study,
    control_study,
    l4_study,
    long_horizon_study,
    noise_study,
    training_data_figure,
    two_stage_study,
)
from .studies.peers import peers_study
from .systems import get_system
from .training import RunFolder, TrainingResult, load_run
from .training.lock import LOCK_NAME, hold_run_lock

__all__ = ["BUDGETS", "C1_STUDIES", "STUDIES", "Budget", "reproduce"]

#: The studies the paper runs on C1 only; other systems get the long-horizon comparison.
C1_STUDIES = ("noise", "l4", "two-stage", "closed-loop")
#: Every study; "control" (the closed-loop benchmark) and "peers" (DMDc, EDMDc, SINDYc on the
#: same test trajectories), beyond the paper, run on every system.
STUDIES = (*C1_STUDIES, "control", "peers")
#: Seed of the paper's training set.
TRAIN_SEED = 0


def reproduce(
    system_name: str,
    budget: str | Budget = "quick",
    out: str | Path | None = None,
    model_run: str | Path | None = None,
    studies: tuple[str, ...] | None = None,
    device: str = "auto",
    log: Callable[[str], None] | None = None,
) -> Path:
    """Run one system's reproduction; returns the report folder.

    Args:
        system_name: "c1", "c2", "c3", or a multi-input system ("arm", "mixed").
        budget: "quick" (a few epochs) or "paper" (full trainings), see :data:`BUDGETS`, or a
            :class:`Budget`.
        out: report folder (default: ``reports/<system>-<budget>-<date>``).
        model_run: reuse this trained run folder for the main model instead of training.
        studies: extra studies to run (default: all of :data:`STUDIES` on C1, and
            "control" and "peers" elsewhere: the paper runs its studies on C1 only).
        device: "auto", "cpu" or "cuda".
    """
    say = log or (lambda msg: print(msg, file=sys.stderr))
    if isinstance(budget, str) and budget not in BUDGETS:
        raise FlinnError(f"budget must be one of {sorted(BUDGETS)}, got {budget!r}")
    system = get_system(system_name)
    if system.paper is None:
        raise FlinnError(f"{system_name} has no paper set-up to reproduce")
    plan = BUDGETS[budget] if isinstance(budget, str) else budget
    if studies is None:
        studies = STUDIES if system.name == "c1" else ("control", "peers")
    unknown = sorted(set(studies) - set(STUDIES))
    if unknown:
        raise FlinnError(f"unknown studies {unknown}: choose from {list(STUDIES)}")
    # What can be refused at once is, before the report folder exists.
    resolve_device(device)
    _check_model_run(model_run, studies)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    folder = Path(out) if out else Path("reports") / f"{system.name}-{plan.name}-{stamp}"
    check_report_folder(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with _report_lock(folder):
        check_report_folder(folder)  # again, now that no other reproduce can start in it
        say(f"report folder: {folder}")
        return _run_studies(StudyContext(system, plan, folder, say, device), model_run, studies)


def _run_studies(ctx: StudyContext, model_run: str | Path | None, studies: tuple[str, ...]) -> Path:
    """Every study of ``studies`` into ``ctx.out``, then the report; returns the folder."""
    system, plan, folder, say = ctx.system, ctx.budget, ctx.out, ctx.say
    started = time.perf_counter()

    main_model, main_result, train = _main_model(ctx, model_run)
    test = ctx.simulate(plan.test_trajectories, seed=TEST_SEED, progress=True)
    horizons = [h for h in DEFAULT_HORIZONS if h <= ctx.paper.duration + 1e-9]
    metrics: dict[str, Any] = _header(ctx, main_model, train, test, horizons)
    metrics["training"] = _training_json(main_result, main_model, model_run)
    if train is not None:
        training_data_figure(ctx, train)
    metrics.update(long_horizon_study(ctx, main_model, test, horizons))
    if "noise" in studies:
        metrics["noise"] = noise_study(ctx, horizons)
    if "l4" in studies:
        metrics["l4"] = l4_study(ctx, _needs(train, "L4"), test, horizons)
    if "two-stage" in studies:
        metrics["two_stage"] = two_stage_study(ctx, _needs(train, "two-stage"), test, horizons)
    if "closed-loop" in studies:
        metrics["closed_loop"] = closed_loop_regulation_study(ctx, main_model)
    if "control" in studies:
        metrics["control"] = control_study(ctx, main_model, _needs(train, "control"))
    if "peers" in studies:
        metrics["peers"] = peers_study(ctx, _needs(train, "peers"), test, horizons)
    metrics["wall_time_s"] = time.perf_counter() - started
    metrics["figures"] = ctx.figures
    write_report(folder, metrics)
    say(
        f"[{system.name}] report written to {folder / 'report.md'} "
        f"({metrics['wall_time_s'] / 60:.1f} min)"
    )
    return folder


#: What a report folder holds: :func:`~flinn.evaluation.report.write_report`'s files, the
#: figures, the studies' runs and the lock.
REPORT_ENTRIES = frozenset(
    {"metrics.json", "report.md", "report.html", "figures", "runs", LOCK_NAME}
)
#: The studies that read the main run's training data.
_NEED_DATA = {"l4": "L4", "two-stage": "two-stage", "control": "control", "peers": "peers"}


def check_report_folder(folder: Path) -> None:
    """FlinnError unless ``folder`` may take a new report: absent, empty, or an earlier
    report of this command without its training runs (which would clash with the new ones)."""
    if not folder.exists():
        return
    if not folder.is_dir():
        raise FlinnError(f"--out {folder} is a file, not a report folder")
    if is_run_folder(folder):
        raise FlinnError(f"--out {folder} is a training run's folder: choose a report folder")
    names = {p.name for p in folder.iterdir()} - {LOCK_NAME}
    if not names:
        return
    own = names <= REPORT_ENTRIES and (folder / "metrics.json").is_file()
    if not own:
        shown = ", ".join(sorted(names)[:3]) + (", ..." if len(names) > 3 else "")
        raise FlinnError(
            f"--out {folder} is not empty and not a flinn report ({shown}): refusing to "
            "overwrite its files; choose a new or empty folder"
        )
    if (folder / "runs").exists():
        raise FlinnError(
            f"--out {folder} holds an earlier report with its training runs: choose a new "
            f"folder (or reuse its model with --model {folder / 'runs' / 'main'})"
        )


@contextlib.contextmanager
def _report_lock(folder: Path) -> Iterator[None]:
    """The report folder's lock: two reproductions never write one folder at once."""
    try:
        with hold_run_lock(folder):
            yield
    except RunLockedError as exc:
        if "in use" not in str(exc):
            raise
        raise RunLockedError(
            f"{folder} is in use by another flinn reproduce: wait for it, or choose another --out"
        ) from None


def _check_model_run(model_run: str | Path | None, studies: tuple[str, ...]) -> None:
    """Before any work: a reused ``--model`` run exists, loads, and has the training data
    (``data.npz``) that the studies asked for read."""
    if model_run is None:
        return
    if not Path(model_run).exists():
        raise FlinnError(f"--model {model_run} does not exist")
    load_run(model_run)  # a checkpoint that does not load is refused now, not after hours
    needing = [label for key, label in _NEED_DATA.items() if key in studies]
    data = RunFolder(Path(model_run)).data
    if needing and not data.is_file():
        raise FlinnError(
            f"the {', '.join(needing)} {'study needs' if len(needing) == 1 else 'studies need'} "
            f"the main run's training data, but --model {model_run} has no {data.name}"
        )


def _needs(train: Dataset | None, study: str) -> Dataset:
    if train is None:
        raise FlinnError(f"the {study} study needs the main run's training data (data.npz)")
    return train


def _main_model(
    ctx: StudyContext, model_run: str | Path | None
) -> tuple[FLNet, TrainingResult | None, Dataset | None]:
    """The main model (trained on the paper's set, or a reused run), its result and data."""
    if model_run is not None:
        source = RunFolder(Path(model_run))
        model = load_run(source.root).model
        train = Dataset.load(source.data) if source.data.is_file() else None
        ctx.say(f"[{ctx.system.name}] reusing the trained model in {source.root}")
        return model, None, train
    train = ctx.simulate(ctx.paper.trajectories, seed=TRAIN_SEED, progress=True)
    result = ctx.train(
        "main",
        train,
        ctx.config(
            ctx.budget.main_minutes[ctx.system.name],
            (ctx.budget.main_epochs or {}).get(ctx.system.name),
        ),
    )
    # Kept with the run, so that `--model` can reuse it with its data.
    train.save(RunFolder(result.run_dir).data)
    return result.model, result, train


def _data_json(data: Dataset, ctx: StudyContext, seed: int) -> dict[str, Any]:
    return {
        "trajectories": data.num_trajectories,
        "duration_s": ctx.paper.duration,
        "rate_hz": ctx.paper.rate,
        "samples": data.num_samples,
        "seed": seed,
    }


def _header(
    ctx: StudyContext, model: FLNet, train: Dataset | None, test: Dataset, horizons: list[float]
) -> dict[str, Any]:
    return {
        "system": ctx.system.name,
        "budget": ctx.budget.name,
        "budget_description": ctx.budget.description,
        "flinn_version": __version__,
        "threads": torch.get_num_threads(),
        "device": str(next(model.parameters()).device),
        "state_names": ctx.state_names,
        "horizons": horizons,
        "data": {
            "train": None if train is None else _data_json(train, ctx, TRAIN_SEED),
            "test": _data_json(test, ctx, TEST_SEED),
        },
    }


_LOSSES = ("total", "l1", "l2", "l3", "l4")


def _training_json(result: TrainingResult | None, model: FLNet, model_run: Any) -> dict[str, Any]:
    out: dict[str, Any] = {
        "eigenvalues_A": model.linear.eigenvalues(),
        "model_config": model.config.to_dict(),
    }
    if result is None:
        # A reused run: its own summary and metrics log say how it was trained.
        folder = RunFolder(Path(model_run))
        summary, history = folder.read_summary(), folder.read_metrics()
        out["reused_run"] = str(model_run)
        if "seconds" in summary and history:
            out.update(
                {
                    "run": str(model_run),
                    "seconds": summary["seconds"],
                    "epochs": summary["epochs_run"],
                    "stopped": summary["stopped"],
                    "initial_validation_error": summary["initial_validation_error"],
                    "best_validation_error": summary["best_validation_error"],
                    "final_losses": {k: float(history[-1][k]) for k in _LOSSES},
                }
            )
        return out
    row = result.history[-1] if result.history else {}
    out.update(
        {
            "run": str(result.run_dir),
            "seconds": result.seconds,
            "epochs": len(result.history),
            "stopped": result.stopped,
            "initial_validation_error": result.initial_validation_error,
            "best_validation_error": result.best_validation_error,
            "final_losses": {k: float(row[k]) for k in _LOSSES if k in row},
        }
    )
    return out
