"""The output folder's record of a search: ``provenance.json`` (the search space, the trial
counts, the best score, the data, the versions) and ``best_config.toml`` (loadable with
``flinn train --config``), both rewritten from the study's trials after every trial."""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..._version import __version__
from ...atomic import atomic_write_text
from ...errors import FlinnError
from ..config import TrainConfig
from ..toml_format import dumps
from .claims import BEST_CONFIG, PROVENANCE
from .space import Parameter, space_to_dict

__all__ = ["OBJECTIVE", "PRUNER_STARTUP_TRIALS", "Record", "write_outputs"]

#: The default pruner: the median rule, once this many trials have finished.
PRUNER_STARTUP_TRIALS = 5

OBJECTIVE = (
    "best validation error of the run: mean |x_hat - x| / std_x, open loop, on the validation "
    "split held out of the training data"
)


@dataclass(frozen=True)
class Record:
    """What provenance.json says of a search besides its trials."""

    optuna_version: str
    study: str
    storage: str
    space: Mapping[str, Parameter]
    base: TrainConfig
    source: dict[str, Any]
    pruner: Any


def write_outputs(record: Record, study: Any, out: Path, state: Any) -> dict[str, Any]:
    """Rewrite ``out``'s provenance.json and best_config.toml from the study's trials (of
    every process); the provenance written. ``state``: Optuna's ``TrialState``."""
    trials = study.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == state.COMPLETE and t.value is not None]
    best = min(complete, key=lambda t: t.value) if complete else None
    payload: dict[str, Any] = {
        "flinn_version": __version__,
        "optuna_version": record.optuna_version,
        "study": record.study,
        "storage": record.storage,
        "objective": OBJECTIVE,
        "direction": "minimize",
        "sampler": "TPESampler",
        "pruner": pruner_label(record.pruner),
        "search_space": space_to_dict(record.space),
        "base_config": record.base.to_dict(),
        "data": record.source,
        "trials": {
            "total": len(trials),
            "complete": len(complete),
            "pruned": sum(t.state == state.PRUNED for t in trials),
            "failed": sum(t.state == state.FAIL for t in trials),
            "running": sum(t.state == state.RUNNING for t in trials),
        },
        "best": None,
        "every_trial": [_entry(t, state) for t in trials],
        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    config = trial_config(best) if best is not None else None
    if best is not None:
        payload["best"] = {
            "trial": best.number,
            "validation_error": best.value,
            "params": dict(best.params),
            "run_dir": best.user_attrs.get("run_dir"),
            "epochs": best.user_attrs.get("epochs"),
            "best_config": BEST_CONFIG if config is not None else None,
        }
    if config is not None:
        _write_best_config(out / BEST_CONFIG, config, best.number, record.study, best.value)
    atomic_write_text(out / PROVENANCE, json.dumps(payload, indent=2) + "\n")
    return payload


def _entry(trial: Any, state: Any) -> dict[str, Any]:
    """One trial in provenance.json; a trial queued again after its worker died says which."""
    entry = {
        "trial": trial.number,
        "state": trial.state.name.lower(),
        "validation_error": trial.value,
        # A queued trial carries the attributes of the one it repeats, not its own folder.
        "run_dir": None if trial.state == state.WAITING else trial.user_attrs.get("run_dir"),
    }
    retried = trial.system_attrs.get("failed_trial")
    if retried is not None:
        entry["repeats_trial"] = retried
    return entry


def trial_config(trial: Any) -> TrainConfig | None:
    """The configuration a trial trained with (None for a trial flinn did not run)."""
    recorded = trial.user_attrs.get("config")
    if not isinstance(recorded, dict):
        return None
    try:
        return TrainConfig.from_dict(recorded)
    except FlinnError:
        return None


def pruner_label(pruner: Any) -> dict[str, Any]:
    """The pruner as provenance.json names it (None: flinn's default)."""
    if pruner is None:
        return {
            "name": "MedianPruner",
            "n_startup_trials": PRUNER_STARTUP_TRIALS,
            "after": "the trial's window curriculum",
        }
    return {"name": type(pruner).__name__, "after": "the trial's window curriculum"}


def _write_best_config(
    path: Path, config: TrainConfig, number: int, study: str, value: float
) -> None:
    header = (
        "# flinn training configuration (edit and pass back with --config)\n"
        f"# the best trial ({number}) of flinn tune study {study!r}: validation error "
        f"{value:.6g}\n"
        "# epochs and max_minutes are the search's per-trial budget: raise them for a full run\n"
    )
    body = dumps(
        config.to_dict(),
        comments={
            "loss": "L = a1 L1 + a2 L2 + a3 L3 + a4 L4 + a5 L5 (L5: one-step term)",
            "model": "architecture",
        },
    )
    atomic_write_text(path, header + body)
