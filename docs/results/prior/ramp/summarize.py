"""Write the tables of docs/prior.md's "The ramp" from the benchmarks/input_hold.py files here.

Files (each one ``benchmarks/input_hold.py`` output on the 50 test trajectories of
docs/results/defaults):

* ``<system>-seed<S>.json``: ``flinn train --system <system> --prior nominal --seed S``
  (the ramp, ``input_hold = "foh"``), its best model;
* ``<system>-untrained.json``: the same model before its first step (the prior alone);
* ``default-<system>-seed<S>.json``: the no-prior default of docs/results/defaults (the
  hold), scored the same way, for the free runs;
* ``c2-exact.json``: C2's exact linearization (the true C2 as the prior, untrained;
  docs/fixed_point.md), and ``no-prior-c2-seed0.json``: ``flinn train --system c2`` with the
  ramp and no prior, for docs/fixed_point.md section 6.

Run from the repository root: ``python docs/results/prior/ramp/summarize.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULTS = HERE.parents[1] / "defaults"
SYSTEMS = ("c1", "c2", "c3")


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def _plain(value: object) -> object:
    if isinstance(value, (float, np.floating)):
        return float(f"{float(value):.4g}")
    return value


def _table(header: list[str], rows: list[list]) -> dict:
    return {"header": header, "rows": [[_plain(v) for v in row] for row in rows]}


def _analytic(system: str) -> np.ndarray:
    """The analytic baseline's mean |error| (horizons, states) on the test trajectories."""
    return np.asarray(_load(DEFAULTS / f"{system}-seed0.json")["analytic"]["mean_abs_error"])


def _mean(files: list[Path], key: str, hold: str) -> np.ndarray:
    return np.mean([np.asarray(_load(p)[key][hold]) for p in files], axis=0)


def untrained(root: Path = HERE) -> dict:
    """The prior alone in Algorithm 1, with each hold, against the analytic baseline."""
    rows = []
    for system in SYSTEMS:
        path = root / f"{system}-untrained.json"
        if not path.is_file():
            continue
        data, analytic = _load(path), _analytic(system)
        errors = {h: np.asarray(data["mean_abs_error"][h]) for h in ("zoh", "foh")}
        for h_i, h in enumerate(data["horizons"]):
            for s_i, name in enumerate(data["state_names"]):
                a = analytic[h_i, s_i]
                zoh, foh = errors["zoh"][h_i, s_i], errors["foh"][h_i, s_i]
                rows.append([system.upper(), float(h), name, a, zoh, foh, zoh / a, foh / a])
    header = ["system", "t (s)", "state", "analytic", "hold", "ramp", "hold / analytic",
              "ramp / analytic"]  # fmt: skip
    return _table(header, rows)


def summary(root: Path = HERE) -> dict:
    """The trained prior models (mean over seeds) in Algorithm 1 with the ramp, against the
    analytic baseline and the no-prior default (mean of docs/results/defaults' seeds)."""
    rows = []
    for system in SYSTEMS:
        mine = sorted(root.glob(f"{system}-seed*.json"))
        if not mine:
            continue
        first = _load(mine[0])
        prior = _mean(mine, "mean_abs_error", "foh")
        as_held = _mean(mine, "mean_abs_error", "zoh")
        defaults = sorted(DEFAULTS.glob(f"{system}-seed?.json"))
        default = np.mean([_load(p)["learned"]["mean_abs_error"] for p in defaults], axis=0)
        analytic = _analytic(system)
        for h_i, h in enumerate(first["horizons"]):
            for s_i, name in enumerate(first["state_names"]):
                p, a, d = prior[h_i, s_i], analytic[h_i, s_i], default[h_i, s_i]
                rows.append([system.upper(), len(mine), float(h), name, p, a, d, p / a, p / d,
                             as_held[h_i, s_i] / d])  # fmt: skip
    header = ["system", "seeds", "t (s)", "state", "prior, ramp", "analytic", "no-prior default",
              "prior / analytic", "prior / default", "scored with the hold / default"]  # fmt: skip
    return _table(header, rows)


def free_runs(root: Path = HERE) -> dict:
    """Free runs (v from the model's own predictions): the prior models with their ramp
    against the no-prior defaults with their hold, mean over the seeds of each."""
    rows = []
    for system in SYSTEMS:
        mine = sorted(root.glob(f"{system}-seed*.json"))
        theirs = sorted(root.glob(f"default-{system}-seed*.json"))
        if not mine or not theirs:
            continue
        first = _load(mine[0])
        prior = _mean(mine, "free_run_mean_abs_error", "foh")
        default = _mean(theirs, "free_run_mean_abs_error", "zoh")
        for h_i, h in enumerate(first["horizons"]):
            for s_i, name in enumerate(first["state_names"]):
                p, d = prior[h_i, s_i], default[h_i, s_i]
                rows.append([system.upper(), len(mine), len(theirs), float(h), name, p, d, p / d])
    header = ["system", "prior seeds", "default seeds", "t (s)", "state", "prior, ramp",
              "no-prior default", "prior / default"]  # fmt: skip
    return _table(header, rows)


def runs(root: Path = HERE) -> dict:
    """Per trained prior model: its training as its run folder's summary recorded it."""
    rows = []
    for system in SYSTEMS:
        for path in sorted(root.glob(f"{system}-seed*.json")):
            data = _load(path)
            s = data["summary"]
            seed = int(path.stem.rsplit("seed", 1)[1])
            default = _load(DEFAULTS / f"{system}-runs.json")["rows"][seed]
            rows.append([system.upper(), seed, s["epochs_run"], s["seconds"], s["best_epoch"],
                         s["best_validation_error"], s["initial_validation_error"], default[1],
                         default[3], s["seconds"] / default[3]])  # fmt: skip
    header = ["system", "seed", "epochs", "training s", "best epoch", "best validation error",
              "initial validation error", "default: epochs", "default: training s",
              "training s / default's"]  # fmt: skip
    return _table(header, rows)


def no_prior(root: Path = HERE) -> dict:
    """C2 without a prior: the exact linearization and an ordinary start, with each hold,
    against the recipe's default (seed 0): validation error and test x1, x3 / analytic."""
    analytic = _analytic("c2")
    default = _load(DEFAULTS / "c2-seed0.json")
    default_val = _load(DEFAULTS / "c2-runs.json")["rows"][0][6]
    exact, ramp = _load(root / "c2-exact.json"), _load(root / "no-prior-c2-seed0.json")
    models = [
        ("exact linearization", "hold", exact["summary"]["validation_error"]["zoh"],
         exact["mean_abs_error"]["zoh"]),
        ("exact linearization", "ramp", exact["summary"]["validation_error"]["foh"],
         exact["mean_abs_error"]["foh"]),
        ("recipe (the default)", "hold", default_val, default["learned"]["mean_abs_error"]),
        ("recipe with the ramp", "ramp", ramp["summary"]["best_validation_error"],
         ramp["mean_abs_error"]["foh"]),
    ]  # fmt: skip
    rows = []
    for label, hold, val, errors in models:
        ratio = np.asarray(errors) / analytic
        rows.append([label, hold, val, *ratio[:, 0], ratio[0, 2]])
    header = ["C2 model (seed 0)", "Algorithm 1", "validation error", "x1 / analytic, 0.1 s",
              "0.5 s", "1 s", "2 s", "x3 / analytic, 0.1 s"]  # fmt: skip
    return _table(header, rows)


TABLES = {"untrained.json": untrained, "summary.json": summary, "free.json": free_runs,
          "runs.json": runs, "no_prior.json": no_prior}  # fmt: skip


if __name__ == "__main__":
    for name, make in TABLES.items():
        (HERE / name).write_text(json.dumps(make(), indent=1) + "\n")
        print(f"wrote {HERE / name}")
