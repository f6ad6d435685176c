"""Write the table of docs/prior.md's "An ensemble of three seeds" from the files here.

Each ``<system>.json`` is ``benchmarks/ensemble.py``'s output for the three no-prior default
runs of that system (seeds 0, 1, 2; the runs of docs/results/prior/ramp/default-*.json) on
the 50 test trajectories of docs/results/defaults. Run from the repository root:
``python docs/results/prior/ensemble/summarize.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULTS = HERE.parents[1] / "defaults"
HEADER = [
    "system",
    "state",
    "ensemble / mean member, 0.1 s",
    "0.5 s",
    "1 s",
    "2 s",
    "ensemble / analytic, 0.1 s",
    "mean member / analytic, 0.1 s",
]


def _plain(value: float) -> float:
    return float(f"{value:.4g}")


def table(root: Path = HERE) -> dict:
    """Per system and state: the ensemble's mean |error| over the members' mean, at each
    horizon, and both over the analytic baseline's at 0.1 s."""
    rows = []
    for path in sorted(root.glob("c*.json")):
        found = json.loads(path.read_text())
        members = np.mean(found["members"], axis=0)  # (horizons, states)
        ensemble = np.asarray(found["ensemble"])
        analytic = json.loads((DEFAULTS / f"{path.stem}-seed0.json").read_text())["analytic"]
        baseline = np.asarray(analytic["mean_abs_error"])
        for j, state in enumerate(found["state_names"]):
            ratios = ensemble[:, j] / members[:, j]
            rows.append(
                [
                    path.stem.upper(),
                    state,
                    *(_plain(r) for r in ratios),
                    _plain(ensemble[0, j] / baseline[0, j]),
                    _plain(members[0, j] / baseline[0, j]),
                ]
            )
    return {"header": HEADER, "rows": rows}


if __name__ == "__main__":
    (HERE / "summary.json").write_text(json.dumps(table(), indent=1) + "\n")
