"""Write the tables of docs/prior.md's "Short and long horizons" from the files here.

Every file is one ``benchmarks/input_hold.py`` output (the 50 test trajectories of
docs/results/defaults; its ``run`` names the training command), and each is compared with
the run that differs from it in that one change only, seed 0 both (:data:`VARIANTS`):

* ``balanced-prior-<system>-seed0.json``: ``--prior nominal`` with ``[loss] balance_horizons
  = true`` (``balanced.toml``), against the same run with the paper's L1
  (docs/results/prior/ramp/<system>-seed0.json);
* ``balanced-default-<system>-seed0.json``: the no-prior recipe with the balanced L1, against
  the recipe (docs/results/prior/ramp/default-<system>-seed0.json);
* ``ramp-default-<system>-seed0.json``: the no-prior recipe with ``[model] input_hold =
  "foh"`` (``ramp.toml``), against the recipe;
* ``long-prior-c3-seed0.json``: ``--prior nominal`` on C3 with ``--max-minutes 50`` instead
  of 15;
* ``pw0-prior-c3-seed0.json``: the same with ``[loss] prior_weight = 0``
  (``prior-weight-0.toml``), no penalty on the corrections;
* ``lr-prior-c3-seed0.json``: the same with the recipe's learning rate (0.0067, no
  ``--learning-rate``) instead of 0.001.

Each model is scored with its own hold. Run from the repository root:
``python docs/results/prior/horizons/summarize.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RAMP = HERE.parent / "ramp"
DEFAULTS = HERE.parents[1] / "defaults"
#: (change, file here, its hold, the run without the change, that run's hold)
VARIANTS = [
    ("balanced L1", "balanced-prior-c1-seed0.json", "foh", "c1-seed0.json", "foh"),
    ("balanced L1", "balanced-prior-c2-seed0.json", "foh", "c2-seed0.json", "foh"),
    ("balanced L1", "balanced-prior-c3-seed0.json", "foh", "c3-seed0.json", "foh"),
    ("balanced L1", "balanced-default-c1-seed0.json", "zoh", "default-c1-seed0.json", "zoh"),
    ("balanced L1", "balanced-default-c3-seed0.json", "zoh", "default-c3-seed0.json", "zoh"),
    ("the ramp", "ramp-default-c1-seed0.json", "foh", "default-c1-seed0.json", "zoh"),
    ("the ramp", "ramp-default-c3-seed0.json", "foh", "default-c3-seed0.json", "zoh"),
    ("50 minutes", "long-prior-c3-seed0.json", "foh", "c3-seed0.json", "foh"),
    ("prior_weight 0", "pw0-prior-c3-seed0.json", "foh", "c3-seed0.json", "foh"),
    ("learning rate 0.0067", "lr-prior-c3-seed0.json", "foh", "c3-seed0.json", "foh"),
]


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def _plain(value: object) -> object:
    if isinstance(value, (float, np.floating)):
        return float(f"{float(value):.4g}")
    return value


def _table(header: list[str], rows: list[list]) -> dict:
    return {"header": header, "rows": [[_plain(v) for v in row] for row in rows]}


def _present(root: Path):  # noqa: ANN202
    """The variants whose file is here, loaded: (change, variant, hold, reference, hold)."""
    for change, name, hold, ref_name, ref_hold in VARIANTS:
        if (root / name).is_file():
            yield change, _load(root / name), hold, _load(RAMP / ref_name), ref_hold


def summary(root: Path = HERE) -> dict:
    """Per variant and state: Algorithm 1's mean |error| over the reference's at each horizon,
    both against the analytic baseline at 0.1 s, and the free run's ratio at 2 s."""
    rows = []
    for change, mine, hold, ref, ref_hold in _present(root):
        system = mine["system"]
        analytic = np.asarray(
            _load(DEFAULTS / f"{system}-seed0.json")["analytic"]["mean_abs_error"]
        )
        ours, theirs = (
            np.asarray(d["mean_abs_error"][h]) for d, h in ((mine, hold), (ref, ref_hold))
        )
        free = [
            np.asarray(d["free_run_mean_abs_error"][h]) for d, h in ((mine, hold), (ref, ref_hold))
        ]
        model = "prior" if mine["prior"] else "no prior"
        for s_i, name in enumerate(mine["state_names"]):
            ratios = list(ours[:, s_i] / theirs[:, s_i])
            rows.append([change, system.upper(), model, name, *ratios,
                         ours[0, s_i] / analytic[0, s_i], theirs[0, s_i] / analytic[0, s_i],
                         free[0][-1, s_i] / free[1][-1, s_i]])  # fmt: skip
    horizons = [f"/ without, {h:g} s" for h in _load(RAMP / "c1-seed0.json")["horizons"]]
    header = ["change", "system", "model", "state", *horizons, "with / analytic, 0.1 s",
              "without / analytic, 0.1 s", "free run, with / without, 2 s"]  # fmt: skip
    return _table(header, rows)


def runs(root: Path = HERE) -> dict:
    """Per variant: its training and the reference's, as their run folders recorded them."""
    rows = []
    for change, mine, _, ref, _ in _present(root):
        s, r = mine["summary"], ref["summary"]
        rows.append([change, mine["system"].upper(), "prior" if mine["prior"] else "no prior",
                     s["epochs_run"], r["epochs_run"], s["seconds"], r["seconds"],
                     s["best_validation_error"], r["best_validation_error"]])  # fmt: skip
    header = ["change", "system", "model", "epochs", "without: epochs", "training s",
              "without: training s", "best validation error",
              "without: best validation error"]  # fmt: skip
    return _table(header, rows)


TABLES = {"summary.json": summary, "runs.json": runs}


if __name__ == "__main__":
    for name, make in TABLES.items():
        (HERE / name).write_text(json.dumps(make(), indent=1) + "\n")
        print(f"wrote {HERE / name}")
