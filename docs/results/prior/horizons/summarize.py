"""Write the tables of docs/prior.md's "Short and long horizons" from the files here.

Every file is one ``benchmarks/input_hold.py`` output (the 50 test trajectories of
docs/results/defaults; its ``run`` names the training command), and each is compared with
the run that differs from it in that one change only, of the same seed (:data:`VARIANTS`;
seed 0 unless the name says otherwise):

* ``balanced-prior-<system>-seed0.json``: ``--prior nominal`` with ``[loss] balance_horizons
  = true`` (``balanced.toml``), against the same run with the paper's L1
  (docs/results/prior/ramp/<system>-seed0.json);
* ``balanced-default-<system>-seed<K>.json``: the no-prior recipe with the balanced L1,
  against the recipe (docs/results/prior/ramp/default-<system>-seed<K>.json; C1: seed 0;
  C3: seeds 0, 1, 2);
* ``ramp-default-<system>-seed<K>.json``: the no-prior recipe with ``[model] input_hold =
  "foh"`` (``ramp.toml``), against the recipe (C1: seed 0; C3: seeds 0, 1, 2);
* ``long-prior-c3-seed0.json``: ``--prior nominal`` on C3 with ``--max-minutes 50`` instead
  of 15;
* ``pw0-prior-c3-seed0.json``: the same with ``[loss] prior_weight = 0``
  (``prior-weight-0.toml``), no penalty on the corrections;
* ``lr-prior-c3-seed0.json``: the same with the recipe's learning rate (0.0067, no
  ``--learning-rate``) instead of 0.001;
* ``sindyc-prior-c1-seed<K>.json``: ``--prior sindyc/c1-seed<K>.py:MODEL``, SINDYc's model
  of the run's own training data written out by ``benchmarks/sindyc_prior.py`` (data only,
  no true f), against the no-prior recipe of the same seed (0, 1, 2).
* ``sindyc-cli-c1-seed<K>.json``: ``flinn train --prior sindyc``, the same fit made inside
  the run on its training split only (its ``prior.py``: ``sindyc-cli/c1-seed<K>.py``),
  against the no-prior recipe of the same seed (0, 1, 2).
* ``lbfgs-default-c3-seed<K>.json``: the no-prior recipe's best model polished by
  ``benchmarks/lbfgs_polish.py`` (L-BFGS on its own training loss, selected on its
  validation split; docs/results/prior/polish/), against the recipe (C3: seeds 0, 1, 2;
  ``lbfgs-default-c2-seed0.json``: C2, seed 0, the one C2 seed with a scored recipe run).
* ``shooting-default-<system>-seed<K>.json``: the no-prior recipe with ``[loss] shooting =
  20`` (``shooting-20.toml``: L1 the mean of the window's one shot and its shots of 20
  steps, each from its measured start), against the recipe (C1 and C3: seeds 0, 1, 2).
* ``shortruns-default-c1-seed<K>.json``: the no-prior recipe on other training data, 300 runs
  of 0.2 s (``flinn simulate --system c1 --trajectories 300 --duration 0.2 --seed K``, then
  ``flinn train --data`` on it with ``--system c1``) instead of the paper's 30 runs of 2 s:
  as many samples, ten times the starts; against the recipe (seeds 0, 1, 2). C3 (seed 0):
  2,400 runs of 1 s instead of 1,200 of 2 s (its recipe's windows are 100 steps, 0.5 s).
* ``midruns-default-c1-seed<K>.json``: the same with 100 runs of 0.6 s (as many samples,
  3.3 times the starts; seeds 0, 1, 2).
* ``pinned-default-<system>-seed0.json``: the no-prior recipe with phi's first coordinate
  pinned to the output x1 (a prototype, ``pinned_output.py`` here), against the recipe
  (C1 and C3, seed 0).
* ``a5-10-default-c3-seed0.json``: the no-prior recipe with ten times its one-step weight
  (``[loss] a5 = 10``, ``a5-10.toml``; C3's default is 1), against the recipe (seed 0).

Each model is scored with its own hold. Run from the repository root:
``python docs/results/prior/horizons/summarize.py``.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RAMP = HERE.parent / "ramp"
#: (change, files here ``<stem>-seed<K>.json``, their hold, the runs without the change
#: ``<stem>-seed<K>.json`` in docs/results/prior/ramp, same seeds, their hold)
VARIANTS = [
    ("balanced L1", "balanced-prior-c1", "foh", "c1", "foh"),
    ("balanced L1", "balanced-prior-c2", "foh", "c2", "foh"),
    ("balanced L1", "balanced-prior-c3", "foh", "c3", "foh"),
    ("balanced L1", "balanced-default-c1", "zoh", "default-c1", "zoh"),
    ("balanced L1", "balanced-default-c3", "zoh", "default-c3", "zoh"),
    ("the ramp", "ramp-default-c1", "foh", "default-c1", "zoh"),
    ("the ramp", "ramp-default-c3", "foh", "default-c3", "zoh"),
    ("50 minutes", "long-prior-c3", "foh", "c3", "foh"),
    ("prior_weight 0", "pw0-prior-c3", "foh", "c3", "foh"),
    ("learning rate 0.0067", "lr-prior-c3", "foh", "c3", "foh"),
    ("SINDYc's model as the prior", "sindyc-prior-c1", "foh", "default-c1", "zoh"),
    ("--prior sindyc", "sindyc-cli-c1", "foh", "default-c1", "zoh"),
    ("L-BFGS polish", "lbfgs-default-c2", "zoh", "default-c2", "zoh"),
    ("L-BFGS polish", "lbfgs-default-c3", "zoh", "default-c3", "zoh"),
    ("multiple shooting, S = 20", "shooting-default-c1", "zoh", "default-c1", "zoh"),
    ("multiple shooting, S = 20", "shooting-default-c3", "zoh", "default-c3", "zoh"),
    ("300 runs of 0.2 s", "shortruns-default-c1", "zoh", "default-c1", "zoh"),
    ("100 runs of 0.6 s", "midruns-default-c1", "zoh", "default-c1", "zoh"),
    ("phi's z1 pinned to x1", "pinned-default-c1", "zoh", "default-c1", "zoh"),
    ("phi's z1 pinned to x1", "pinned-default-c3", "zoh", "default-c3", "zoh"),
    ("a5 = 10", "a5-10-default-c3", "zoh", "default-c3", "zoh"),
    ("2,400 runs of 1 s", "shortruns-default-c3", "zoh", "default-c3", "zoh"),
]


def _ramp_script():  # noqa: ANN202
    """docs/results/prior/ramp/summarize.py, whose table helpers these tables share."""
    spec = importlib.util.spec_from_file_location("ramp_summarize", RAMP / "summarize.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_RAMP = _ramp_script()
_load, _table, _analytic = _RAMP._load, _RAMP._table, _RAMP._analytic


def _present(root: Path):  # noqa: ANN202
    """Per variant with files here: (change, its files, hold, the references, their hold),
    the files loaded, in seed order."""
    for change, stem, hold, ref_stem, ref_hold in VARIANTS:
        mine = sorted(root.glob(f"{stem}-seed*.json"))
        if mine:
            seeds = [p.stem.rsplit("-seed", 1)[1] for p in mine]
            refs = [_load(RAMP / f"{ref_stem}-seed{k}.json") for k in seeds]
            yield change, [_load(p) for p in mine], hold, refs, ref_hold


def _mean(runs: list[dict], key: str, hold: str) -> np.ndarray:
    return np.mean([np.asarray(r[key][hold]) for r in runs], axis=0)


def summary(root: Path = HERE) -> dict:
    """Per variant and state: Algorithm 1's mean |error| (mean over seeds) over the same
    seeds' without the change at each horizon, both against the analytic baseline at 0.1 s,
    and the free runs' ratio at 2 s."""
    rows = []
    for change, mine, hold, refs, ref_hold in _present(root):
        system = mine[0]["system"]
        analytic = _analytic(system)
        ours, theirs = _mean(mine, "mean_abs_error", hold), _mean(refs, "mean_abs_error", ref_hold)
        key = "free_run_mean_abs_error"
        free = _mean(mine, key, hold)[-1] / _mean(refs, key, ref_hold)[-1]
        model = "prior" if mine[0]["prior"] else "no prior"
        for s_i, name in enumerate(mine[0]["state_names"]):
            ratios = list(ours[:, s_i] / theirs[:, s_i])
            rows.append([change, system.upper(), model, len(mine), name, *ratios,
                         ours[0, s_i] / analytic[0, s_i], theirs[0, s_i] / analytic[0, s_i],
                         free[s_i]])  # fmt: skip
    horizons = [f"/ without, {h:g} s" for h in _load(RAMP / "c1-seed0.json")["horizons"]]
    header = ["change", "system", "model", "seeds", "state", *horizons,
              "with / analytic, 0.1 s", "without / analytic, 0.1 s",
              "free run, with / without, 2 s"]  # fmt: skip
    return _table(header, rows)


def runs(root: Path = HERE) -> dict:
    """Per variant and seed: its training and the reference's, as their run folders
    recorded them."""
    rows = []
    for change, mine, _, refs, _ in _present(root):
        for run, ref in zip(mine, refs, strict=True):
            s, r = run["summary"], ref["summary"]
            seed = int(run["run"].split("--seed ", 1)[1].split()[0])
            rows.append([change, run["system"].upper(), "prior" if run["prior"] else "no prior",
                         seed, s["epochs_run"], r["epochs_run"], s["seconds"], r["seconds"],
                         s["best_validation_error"], r["best_validation_error"]])  # fmt: skip
    header = ["change", "system", "model", "seed", "epochs", "without: epochs", "training s",
              "without: training s", "best validation error",
              "without: best validation error"]  # fmt: skip
    return _table(header, rows)


TABLES = {"summary.json": summary, "runs.json": runs}


if __name__ == "__main__":
    for name, make in TABLES.items():
        (HERE / name).write_text(json.dumps(make(), indent=1) + "\n")
        print(f"wrote {HERE / name}")
