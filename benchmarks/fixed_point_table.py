"""Render docs/fixed_point.md's tables from the fixed-point runs and the gradient diagnosis.

    PYTHONPATH=src:benchmarks python benchmarks/fixed_point_table.py && python docs/refresh.py

Reads ``docs/results/fixed_point/trainings/*.json`` (benchmarks/fixed_point_run.py) and
``docs/results/fixed_point/gradients.json`` (benchmarks/fixed_point_gradients.py); writes
``variants.json``, ``l1.json``, ``gradient-table.json``, ``zoh.json`` and ``one-epoch.json``
beside them, each ``{"header": [...], "rows": [...]}``.
"""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

from fixed_point_run import exact_start_config

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results" / "fixed_point"
VARIANT_HEADER = [
    "run",
    "change",
    "epochs (run / planned)",
    "stopped",
    "initial validation error",
    "best validation error",
    "last validation error",
    "best drift",
    "last drift",
    "largest drift",
]


def variants() -> dict:
    """One row per run, sorted by name; drifts are ``error / initial - 1`` (largest: of the
    worst epoch)."""
    rows = []
    for path in sorted((RESULTS / "trainings").glob("*.json")):
        r = json.loads(path.read_text())
        changes = dict(r["changes"])
        if r.get("data", "default") != "default":
            changes = {"data": r["data"], **changes}
        change = ", ".join(f"{k} = {v}" for k, v in changes.items()) or "none"
        rows.append(
            [
                r["name"],
                change,
                f"{r['epochs_run']} / {r['epochs_planned']}",
                r["stopped"],
                r["initial_validation_error"],
                r["best_validation_error"],
                r["last_validation_error"],
                r["best_drift"],
                r["last_drift"],
                r["max_validation_error"] / r["initial_validation_error"] - 1.0,
            ]
        )
    return {"header": VARIANT_HEADER, "rows": rows}


def l1_table() -> dict:
    """Per run, the lowest epoch-mean L1 at windows 10 and 50 (the window of each epoch from
    the run's config), beside the exact start's own L1 there (gradients.json); default-data
    runs only."""
    start = json.loads((RESULTS / "gradients.json").read_text())["l1_at_start"]
    rows = [["exact start (no training)", start["10"], start["50"]]]
    for path in sorted((RESULTS / "trainings").glob("*.json")):
        r = json.loads(path.read_text())
        if r.get("data", "default") != "default" or "model.input_hold" in r["changes"]:
            continue  # the exact start's L1 above is on the default data, with the hold
        config = exact_start_config({k: ast.literal_eval(v) for k, v in r["changes"].items()})
        best = {10: math.inf, 50: math.inf}
        for epoch, l1 in enumerate(r["l1"]):
            window = config.window_for_epoch(epoch)
            if window in best:
                best[window] = min(best[window], l1)
        rows.append([r["name"], *(b if math.isfinite(b) else "-" for b in best.values())])
    header = ["run", "lowest epoch-mean L1, window 10", "lowest epoch-mean L1, window 50"]
    return {"header": header, "rows": rows}


def gradient_tables() -> dict[str, dict]:
    """The diagnosis's tables, as stored by benchmarks/fixed_point_gradients.py."""
    g = json.loads((RESULTS / "gradients.json").read_text())
    return {
        "gradient-table": {"header": g["gradient_header"], "rows": g["gradients"]},
        "zoh": {"header": g["zoh_header"], "rows": g["zoh_residual"]},
        "one-epoch": {"header": g["one_epoch_header"], "rows": g["one_epoch"]},
    }


def tables() -> dict[str, dict]:
    """Every table this script writes, by file stem."""
    return {"variants": variants(), "l1": l1_table(), **gradient_tables()}


def main() -> None:
    for stem, table in tables().items():
        (RESULTS / f"{stem}.json").write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main()
