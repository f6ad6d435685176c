"""Write docs/results/prior/summary.json from the ``flinn evaluate --json`` files beside it.

Per system, horizon and state: the mean |x_hat - x| of the ``--prior nominal`` model (mean
over the seeds found), the analytic baseline's (the prior alone), the no-prior default's (mean
over docs/results/defaults/<system>-seed*.json, the same 50 test trajectories), and the two
ratios. Run from the repository root: ``python docs/results/prior/summarize.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULTS = HERE.parent / "defaults"
HEADER = [
    "system",
    "seeds",
    "t (s)",
    "state",
    "with prior",
    "analytic (prior alone)",
    "no-prior default",
    "with prior / analytic",
    "with prior / default",
]


def _errors(paths: list[Path], block: str) -> np.ndarray:
    """Mean |error| (seeds, horizons, states) of ``block`` in each file."""
    return np.asarray(
        [json.loads(p.read_text())[block]["mean_abs_error"] for p in paths], dtype=np.float64
    )


def summary(root: Path = HERE) -> dict:
    """The table as ``{"header": [...], "rows": [...]}`` (numbers as floats)."""
    rows = []
    for system in ("c1", "c2", "c3"):
        mine = sorted(root.glob(f"{system}-seed*.json"))
        if not mine:
            continue
        first = json.loads(mine[0].read_text())
        prior = _errors(mine, "learned").mean(axis=0)
        defaults = sorted(DEFAULTS.glob(f"{system}-seed?.json"))
        # The analytic baseline where the evaluation ran it, else the defaults' (the same 50
        # test trajectories: flinn simulate --system S --trajectories 50 --seed 1000).
        with_baseline = [p for p in mine if "analytic" in json.loads(p.read_text())]
        analytic = _errors(with_baseline or defaults[:1], "analytic").mean(axis=0)
        default = _errors(defaults, "learned").mean(axis=0)
        for h_i, h in enumerate(first["horizons"]):
            for s_i, name in enumerate(first["state_names"]):
                p, a, d = prior[h_i, s_i], analytic[h_i, s_i], default[h_i, s_i]
                rows.append([system.upper(), len(mine), float(h), name, p, a, d, p / a, p / d])
    return {"header": HEADER, "rows": [[_plain(v) for v in row] for row in rows]}


def _plain(value: object) -> object:
    return float(value) if isinstance(value, np.floating) else value


if __name__ == "__main__":
    (HERE / "summary.json").write_text(json.dumps(summary(), indent=1) + "\n")
