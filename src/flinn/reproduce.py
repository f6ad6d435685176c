"""``flinn reproduce``: the paper's section IV-V studies for one system, into a report folder.

This module only sequences the studies of :mod:`flinn.studies` and writes the report.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch

from ._version import __version__
from .atomic import atomic_write_text
from .data import Dataset
from .errors import ArgumentError, FlinnError, RunLockedError, StudyError
from .evaluation.metrics import DEFAULT_HORIZONS
from .evaluation.report import write_report
from .models import FLNet
from .output_paths import is_run_folder
from .runtime import available_cores, resolve_device
from .studies import BUDGETS, TEST_SEED, Budget, StudyContext
from .studies.control import control_settings
from .studies.peers import peers_block
from .studies.plan import (
    CONTROL_MAIN,
    CONTROL_TRAINED,
    LONG_HORIZON,
    MAIN,
    PEERS,
    TEST_SET,
    TRAIN_SEED,
    TRAINING_SET,
    merge_peer_fits,
    study_tasks,
)
from .studies.pool import Outcome, WorkerSpec, run_tasks
from .systems import get_system
from .training import RunFolder, TrainingResult, load_run
from .training.lock import LOCK_NAME, hold_run_lock

__all__ = ["BUDGETS", "C1_STUDIES", "STUDIES", "TRAIN_SEED", "Budget", "reproduce"]

#: The studies the paper runs on C1 only; other systems get the long-horizon comparison.
C1_STUDIES = ("noise", "l4", "two-stage", "closed-loop")
#: Every study; "control" (the closed-loop benchmark) and "peers" (DMDc, EDMDc, SINDYc on the
#: same test trajectories), beyond the paper, run on every system.
STUDIES = (*C1_STUDIES, "control", "peers")


def reproduce(
    system_name: str,
    budget: str | Budget = "quick",
    out: str | Path | None = None,
    model_run: str | Path | None = None,
    studies: tuple[str, ...] | None = None,
    device: str = "auto",
    log: Callable[[str], None] | None = None,
    jobs: int | None = None,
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
        log: where the progress lines go (default: stderr).
        jobs: how many studies run at once, each in a worker process with this process's
            torch threads (default: the CPU cores this process may use; 1: one after another
            in this process). The report is the same in kind either way. The workers are
            spawned: a script that calls this with ``jobs`` > 1 must do so under
            ``if __name__ == "__main__":``.

    Raises:
        StudyError: a study failed; the others' results are in the report folder.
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
    if jobs is None:
        jobs = available_cores()
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ArgumentError(f"jobs must be a positive integer, got {jobs!r}")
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
        ctx = StudyContext(system, plan, folder, say, device)
        return _run_studies(ctx, model_run, studies, jobs)


def _run_studies(
    ctx: StudyContext, model_run: str | Path | None, studies: tuple[str, ...], jobs: int
) -> Path:
    """Every study of ``studies`` into ``ctx.out`` (``jobs`` at once), then the report;
    returns the folder. A study that fails leaves the others' results in the report
    (metrics.json alone where the main model's evaluation failed) and raises StudyError."""
    folder, say = ctx.out, ctx.say
    started = time.perf_counter()
    horizons = [h for h in DEFAULT_HORIZONS if h <= ctx.paper.duration + 1e-9]
    spec = WorkerSpec(ctx.system.name, ctx.budget, folder, ctx.device, torch.get_num_threads())
    tasks = study_tasks(studies, reuse=model_run is not None)
    shared = {"horizons": horizons, "model_run": model_run}
    outcomes = run_tasks(tasks, spec, shared, jobs, say)
    metrics = _metrics(ctx, outcomes, horizons, model_run)
    metrics["wall_time_s"] = time.perf_counter() - started
    metrics["jobs"] = jobs
    # Each step's wall and CPU seconds (the CPU of its process: a worker runs one at a time).
    metrics["steps"] = {
        name: {"seconds": o.seconds, "cpu_seconds": o.cpu_seconds}
        for name, o in outcomes.items()
        if o.error is None
    }
    metrics["figures"] = ctx.figures
    failed = {name: o.error for name, o in outcomes.items() if o.error is not None}
    if all(key in metrics for key in _REPORT_NEEDS):
        write_report(folder, metrics)
        written = folder / "report.md"
    else:  # the report has nothing to stand on: keep the studies' numbers
        written = folder / "metrics.json"
        atomic_write_text(written, json.dumps(metrics, indent=2) + "\n")
    done = f"({metrics['wall_time_s'] / 60:.1f} min, {metrics['wall_time_s']:.0f} s"
    say(f"[{ctx.system.name}] report written to {written} {done}, {jobs} job(s))")
    if failed:
        first, why = next(iter(failed.items()))
        raise StudyError(
            f"{len(failed)} of {len(outcomes)} reproduction steps failed ({', '.join(failed)}); "
            f"first: {first}: {why}; the others' results are in {written}"
        )
    return folder


#: The metrics.json blocks that the report cannot render without.
_REPORT_NEEDS = ("training", "long_horizon", "data")


def _metrics(
    ctx: StudyContext, outcomes: dict[str, Outcome], horizons: list[float], model_run: Any
) -> dict[str, Any]:
    """metrics.json (less its wall time and figures) from the tasks' outcomes, in the report's
    order: the blocks of every study whose tasks all succeeded; their figures into ctx."""
    values = {name: o.value for name, o in outcomes.items() if o.error is None}
    for name in values:
        ctx.curves.update(outcomes[name].curves)

    def succeeded(*names: str) -> bool:
        """Whether every task named succeeded; if so their figures join the report's."""
        if not all(name in values for name in names):
            return False
        for name in names:
            ctx.figures.update(outcomes[name].figures)
        return True

    main, train, test = values.get(MAIN), values.get(TRAINING_SET), values.get(TEST_SET)
    metrics = _header(ctx, main.model if main else None, train, test, horizons)
    if main is not None:
        metrics["training"] = _training_json(main.result, main.model, model_run)
    succeeded(TRAINING_SET)
    if succeeded(LONG_HORIZON):
        metrics.update(values[LONG_HORIZON])
    for key, name in _STUDY_BLOCKS.items():
        if succeeded(name):
            metrics[key] = values[name]
    if succeeded(CONTROL_MAIN, CONTROL_TRAINED):
        metrics["control"] = {
            **control_settings(ctx),
            "paper_loss": values[CONTROL_MAIN].to_dict(),
            "control": values[CONTROL_TRAINED],
        }
    peers = [name for name in outcomes if name.startswith(f"{PEERS}: ")]
    if peers and succeeded(*peers):
        metrics["peers"] = peers_block(ctx, merge_peer_fits([values[name] for name in peers]))
    return metrics


#: The metrics.json block of each study that is one task (by its name).
_STUDY_BLOCKS = {
    "noise": "noise",
    "l4": "l4",
    "two_stage": "two-stage",
    "closed_loop": "closed-loop",
}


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


def _data_json(data: Dataset, ctx: StudyContext, seed: int) -> dict[str, Any]:
    return {
        "trajectories": data.num_trajectories,
        "duration_s": ctx.paper.duration,
        "rate_hz": ctx.paper.rate,
        "samples": data.num_samples,
        "seed": seed,
    }


def _header(
    ctx: StudyContext,
    model: FLNet | None,
    train: Dataset | None,
    test: Dataset | None,
    horizons: list[float],
) -> dict[str, Any]:
    device = next(model.parameters()).device if model is not None else resolve_device(ctx.device)
    header = {
        "system": ctx.system.name,
        "budget": ctx.budget.name,
        "budget_description": ctx.budget.description,
        "flinn_version": __version__,
        "threads": torch.get_num_threads(),
        "device": str(device),
        "state_names": ctx.state_names,
        "horizons": horizons,
    }
    if test is not None:  # the report's data block (absent where the test set failed)
        header["data"] = {
            "train": None if train is None else _data_json(train, ctx, TRAIN_SEED),
            "test": _data_json(test, ctx, TEST_SEED),
        }
    return header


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
