"""Collect the window-400 polish of C2's recipe from an ordinary start (docs/fixed_point.md,
section 4) into one table.

Per seed S, in WORK (each a CLI command, one torch thread):

    flinn train --system c2 --seed S --no-control-model --out runS
    flinn train --init runS --system c2 --config w400.toml --max-minutes 2.7 --out polS
    flinn simulate --system c2 --trajectories 50 --seed 1000 --out test.npz
    flinn evaluate --model runS --data test.npz --json eval-runS.json   (and polS)

with ``w400.toml`` = ``window = 400``, ``curriculum = []``, ``learning_rate`` the recipe's / 10,
``epochs = 132`` (the time budget stops it first). Then

    python benchmarks/fixed_point_polish.py WORK docs/results/fixed_point/polish.json 0 1 2

writes each seed's best validation error (the trainer's own validation split: the selection
set, never the test set) before and after the polish, the training seconds of each, and the
test set's learned / analytic mean |error| of x1 at 0.5, 1 and 2 s before and after.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HORIZONS = (0.5, 1.0, 2.0)


def _ratio_x1(evaluation: dict, horizon: float) -> float:
    """Learned / analytic mean |error| of the first state at ``horizon`` (s)."""
    k = evaluation["horizons"].index(horizon)
    learned = evaluation["learned"]["mean_abs_error"][k][0]
    return learned / evaluation["analytic"]["mean_abs_error"][k][0]


def row(work: Path, seed: int) -> list:
    """One seed's row of the table."""
    out = [seed]
    for name in (f"run{seed}", f"pol{seed}"):
        summary = json.loads((work / name / "summary.json").read_text())
        out += [summary["best_validation_error"], summary["epochs_run"], summary["seconds"]]
    for name in (f"run{seed}", f"pol{seed}"):
        evaluation = json.loads((work / f"eval-{name}.json").read_text())
        out += [_ratio_x1(evaluation, h) for h in HORIZONS]
    return out


def main(work: Path, result: Path, seeds: list[int]) -> None:
    header = ["seed", "recipe: best validation error", "recipe: epochs", "recipe: s",
              "polish: best validation error", "polish: epochs", "polish: s"]  # fmt: skip
    header += [f"{w}: x1 learned / analytic at {h:g} s" for w in ("recipe", "polish")
               for h in HORIZONS]  # fmt: skip
    table = {
        "command": "see benchmarks/fixed_point_polish.py (the CLI steps, one torch thread, the "
        "shared 2-core machine: two seeds at a time, nice 5)",
        "header": header,
        "rows": [row(work, s) for s in seeds],
    }
    result.write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]), [int(s) for s in sys.argv[3:]])
