"""C1 with the prior on the default run's data since 2026-12-22 (docs/prior.md, "C1's new
default data, with the prior").

Files here: ``c1-seed<S>.json``, ``benchmarks/input_hold.py`` on ``flinn train --system c1
--prior nominal --seed S --learning-rate 0.001 --max-minutes 15 --no-control-model``, whose
predictor now trains on 300 runs of 0.2 s. Against the same command on the paper's 30 runs
of 2 s (``../ramp/c1-seed<S>.json``), and the no-prior default on each data set
(``../horizons/shortruns-default-c1-seed<S>.json``, ``../ramp/default-c1-seed<S>.json``),
every model scored with its own hold on the 50 test trajectories, mean over the seeds, as a
ratio to the analytic baseline (docs/results/defaults). Writes ``table.json``.

Run from the repository root: ``python docs/results/prior/short_runs/summarize.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
PRIOR = HERE.parent
SEEDS = (0, 1, 2)
#: Each column: a header and the files of its model (``{seed}`` filled in), with its hold.
COLUMNS = (
    ("prior, 300 runs of 0.2 s / analytic", HERE / "c1-seed{seed}.json", "foh"),
    ("prior, the paper's 30 runs of 2 s / analytic", PRIOR / "ramp/c1-seed{seed}.json", "foh"),
    (
        "no prior (default), 300 runs of 0.2 s / analytic",
        PRIOR / "horizons/shortruns-default-c1-seed{seed}.json",
        "zoh",
    ),
    ("no prior, the paper's data / analytic", PRIOR / "ramp/default-c1-seed{seed}.json", "zoh"),
)


def _load(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def ratios(pattern: Path, hold: str) -> np.ndarray:
    """Mean over the seeds of the model's mean |error| over the analytic baseline's,
    ``(horizons, states)``."""
    analytic = np.asarray(
        _load(PRIOR.parents[0] / "defaults/c1-seed0.json")["analytic"]["mean_abs_error"]
    )
    errors = [
        np.asarray(_load(Path(str(pattern).format(seed=s)))["mean_abs_error"][hold])
        for s in SEEDS
    ]
    return np.mean(errors, axis=0) / analytic


def table() -> dict:
    """The ``{"header", "rows"}`` table: one row per horizon and state."""
    first = _load(HERE / "c1-seed0.json")
    columns = [ratios(pattern, hold) for _, pattern, hold in COLUMNS]
    rows = [
        [h, name, *(float(f"{c[i, j]:.4g}") for c in columns)]
        for i, h in enumerate(first["horizons"])
        for j, name in enumerate(first["state_names"])
    ]
    return {"header": ["t (s)", "state", *(c[0] for c in COLUMNS)], "rows": rows}


if __name__ == "__main__":
    out = HERE / "table.json"
    out.write_text(json.dumps(table(), indent=1) + "\n", encoding="utf-8")
    print(f"wrote {out}")
