"""Write the tables of docs/prior.md's "Every step alike" from the files here.

Files (each one ``benchmarks/input_hold.py`` output on the 50 test trajectories of
docs/results/defaults), all trained with ``[loss] balance_horizons = true``:

* ``prior-<system>-seed<S>.json``: ``flinn train --system <system> --prior nominal --seed S
  --learning-rate 0.001 --max-minutes 15 --no-control-model`` (the ramp), against the same
  runs with the paper's L1 in docs/results/prior/ramp;
* ``default-<system>-seed<S>.json``: ``flinn train --system <system> --seed S
  --no-control-model`` (the recipe, the hold), against the no-prior defaults scored the
  same way in docs/results/prior/ramp (``default-*``).

Run from the repository root: ``python docs/results/balanced/summarize.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RAMP = HERE.parent / "prior" / "ramp"
DEFAULTS = HERE.parent / "defaults"
SYSTEMS = ("c1", "c2", "c3")
#: kind -> (label, where the paper-L1 runs are, their file prefix, the hold they are scored with)
KINDS = {"prior": ("prior", RAMP, "", "foh"), "default": ("no prior", RAMP, "default-", "zoh")}


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def _plain(value: object) -> object:
    if isinstance(value, (float, np.floating)):
        return float(f"{float(value):.4g}")
    return value


def _table(header: list[str], rows: list[list]) -> dict:
    return {"header": header, "rows": [[_plain(v) for v in row] for row in rows]}


def _mean(files: list[Path], key: str, hold: str) -> np.ndarray:
    return np.mean([np.asarray(_load(p)[key][hold]) for p in files], axis=0)


def _pairs(root: Path):  # noqa: ANN202
    """(system, kind, balanced files, paper-L1 files, hold) for every pair with files."""
    for system in SYSTEMS:
        for kind, (_, ref_dir, prefix, hold) in KINDS.items():
            mine = sorted(root.glob(f"{kind}-{system}-seed*.json"))
            theirs = sorted(ref_dir.glob(f"{prefix}{system}-seed*.json"))
            if mine and theirs:
                yield system, kind, mine, theirs, hold


def _analytic(system: str) -> np.ndarray:
    return np.asarray(_load(DEFAULTS / f"{system}-seed0.json")["analytic"]["mean_abs_error"])


def _compare(root: Path, key: str, with_analytic: bool) -> dict:
    rows = []
    for system, kind, mine, theirs, hold in _pairs(root):
        first = _load(mine[0])
        bal, ref = _mean(mine, key, hold), _mean(theirs, key, hold)
        analytic = _analytic(system)
        for h_i, h in enumerate(first["horizons"]):
            for s_i, name in enumerate(first["state_names"]):
                b, r, a = bal[h_i, s_i], ref[h_i, s_i], analytic[h_i, s_i]
                row = [system.upper(), KINDS[kind][0], len(mine), len(theirs), float(h), name,
                       b, r, b / r]  # fmt: skip
                rows.append(row + ([a, b / a, r / a] if with_analytic else []))
    header = ["system", "model", "seeds", "paper-L1 seeds", "t (s)", "state", "balanced",
              "paper L1", "balanced / paper L1"]  # fmt: skip
    extra = ["analytic", "balanced / analytic", "paper L1 / analytic"]
    return _table(header + (extra if with_analytic else []), rows)


def summary(root: Path = HERE) -> dict:
    """Algorithm 1 (the model's own hold), mean over seeds, against the paper's L1."""
    return _compare(root, "mean_abs_error", with_analytic=True)


def free_runs(root: Path = HERE) -> dict:
    """Free runs (nothing measured after x(0)), mean over seeds, against the paper's L1."""
    return _compare(root, "free_run_mean_abs_error", with_analytic=False)


def runs(root: Path = HERE) -> dict:
    """Per balanced run: its training as its run folder's summary recorded it."""
    rows = []
    for system, kind, mine, _, _ in _pairs(root):
        for path in mine:
            s = _load(path)["summary"]
            seed = int(path.stem.rsplit("seed", 1)[1])
            rows.append([system.upper(), KINDS[kind][0], seed, s["epochs_run"], s["seconds"],
                         s["best_epoch"], s["best_validation_error"]])  # fmt: skip
    header = ["system", "model", "seed", "epochs", "training s", "best epoch",
              "best validation error"]  # fmt: skip
    return _table(header, rows)


TABLES = {"summary.json": summary, "free.json": free_runs, "runs.json": runs}


if __name__ == "__main__":
    for name, make in TABLES.items():
        (HERE / name).write_text(json.dumps(make(), indent=1) + "\n")
        print(f"wrote {HERE / name}")
