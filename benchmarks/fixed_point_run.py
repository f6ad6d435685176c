"""Train C2's recipe from its exact feedback linearization and record the validation drift.

    python benchmarks/fixed_point_run.py NAME [KEY=VALUE ...] [--epochs N]

The start is the true C2 as a prior (benchmarks/c2_true_prior.py) with every correction at
zero, so the untrained model is the exact linearization in Algorithm 1; ``prior_weight = 0``
so nothing but the recipe's loss holds it there. ``KEY=VALUE`` lays one change over the
recipe (``learning_rate=1e-4``, ``loss.a3=0``, ``model.rate_scale=10``; values are Python
literals); ``data=held-v`` trains on benchmarks/fixed_point_data.py's data instead of the
default C2 data (seed 0). Writes ``docs/results/fixed_point/trainings/NAME.json``: the change,
the validation error before training and after every epoch, the best and the last, and their
drift relative to the start. A diagnosis: the start uses the true f (benchmarks/RESULTS.md
section 9, issue 24).
"""

from __future__ import annotations

import ast
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

from flinn.generation import simulate_dataset
from flinn.systems import get_system
from flinn.training import train
from flinn.training.config import TrainConfig
from flinn.training.recipes import default_config

PRIOR = str(Path(__file__).with_name("c2_true_prior.py")) + ":TRUE"
OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "fixed_point" / "trainings"


def exact_start_config(changes: dict[str, object]) -> TrainConfig:
    """C2's recipe with the true-C2 prior, ``prior_weight = 0`` and ``changes`` laid over."""
    config = default_config("c2")
    # input_hold "zoh": the hold of every run here (a prior run now ramps v by default;
    # model.input_hold='foh' as a change gives the ramp).
    model = dataclasses.replace(config.model, prior=PRIOR, input_hold="zoh")
    loss = dataclasses.replace(config.loss, prior_weight=0.0)
    config = config.replace(model=model, loss=loss)
    for key, value in changes.items():
        table, _, field = key.rpartition(".")
        if table:
            part = dataclasses.replace(getattr(config, table), **{field: value})
            config = config.replace(**{table: part})
        else:
            config = config.replace(**{field: value})
    return config


def parse(args: list[str]) -> dict[str, object]:
    """``KEY=VALUE`` pairs, each value a Python literal (a bare word stays a string)."""
    changes: dict[str, object] = {}
    for arg in args:
        key, _, text = arg.partition("=")
        try:
            changes[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            changes[key] = text
    return changes


def main(name: str, *args: str) -> None:
    torch.set_num_threads(1)
    changes = parse(list(args))
    data = changes.pop("data", "default")
    config = exact_start_config(changes)
    if data == "held-v":
        from fixed_point_data import held_v_dataset

        dataset = held_v_dataset()
    else:
        dataset = simulate_dataset(get_system("c2"), seed=0)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fixed-point-") as tmp:
        result = train(dataset, config, tmp, progress=False)
        rows = [json.loads(line) for line in (Path(tmp) / "metrics.jsonl").read_text().splitlines()]
    seconds = time.perf_counter() - start
    initial = result.initial_validation_error
    vals = [row["val_error"] for row in rows]
    record = {
        "name": name,
        "data": data,
        "changes": {k: repr(v) for k, v in changes.items()},
        "epochs_run": len(rows),
        "epochs_planned": config.epochs,
        "stopped": result.stopped,
        "initial_validation_error": initial,
        "best_validation_error": result.best_validation_error,
        "last_validation_error": vals[-1],
        "max_validation_error": max(vals),
        "best_drift": result.best_validation_error / initial - 1.0,
        "last_drift": vals[-1] / initial - 1.0,
        "validation_errors": vals,
        "lr": [row["lr"] for row in rows],
        "l1": [row["l1"] for row in rows],
        "seconds": seconds,
    }
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{name}.json").write_text(json.dumps(record, indent=1) + "\n")
    keys = ("initial_validation_error", "best_validation_error", "last_validation_error")
    print(json.dumps({k: record[k] for k in (*keys, "last_drift", "epochs_run", "seconds")}))


if __name__ == "__main__":
    main(*sys.argv[1:])
