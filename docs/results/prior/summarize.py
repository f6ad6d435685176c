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


#: The variants tried, seed 0 (each a ``flinn evaluate --json`` file here or under
#: variants/; "untrained" is the prior model before training, evaluated the same way).
VARIANTS = {
    "c1-untrained.json": ("c1", "untrained: the prior in Algorithm 1, zero corrections"),
    "c1-pw1-seed0.json": ("c1", "learning rate 1e-3, prior_weight 1, 15 min"),
    "c3-untrained.json": ("c3", "untrained: the prior in Algorithm 1, zero corrections"),
}


def variants(root: Path = HERE) -> dict:
    """Per variant, horizon and state: its mean |error| and its ratio to the analytic
    baseline (the defaults' file of its system: the same test trajectories)."""
    rows = []
    for file, (system, label) in VARIANTS.items():
        path = root / file if (root / file).is_file() else root / "variants" / file
        if not path.is_file():
            continue
        analytic = _errors(sorted(DEFAULTS.glob(f"{system}-seed?.json"))[:1], "analytic")[0]
        data = json.loads(path.read_text())
        errors = np.asarray(data["learned"]["mean_abs_error"], dtype=np.float64)
        for h_i, h in enumerate(data["horizons"]):
            for s_i, name in enumerate(data["state_names"]):
                e, a = errors[h_i, s_i], analytic[h_i, s_i]
                rows.append([system.upper(), label, float(h), name, float(e), float(a), e / a])
    header = ["system", "variant (seed 0)", "t (s)", "state", "error", "analytic", "ratio"]
    return {"header": header, "rows": [[_plain(v) for v in row] for row in rows]}


def learning_rates(root: Path = HERE) -> dict:
    """C1 seed 0's validation error per epoch at the recipe's learning rate (a first run,
    stopped after 14 epochs) and at 1e-3, from the runs' metrics.jsonl under variants/."""
    runs = {}
    for lr in ("0.0069", "1e-3"):
        lines = (root / "variants" / f"c1-lr{lr}-metrics.jsonl").read_text().splitlines()
        runs[lr] = {row["epoch"]: row for row in map(json.loads, lines)}
    rows = []
    for epoch in sorted(set(runs["0.0069"]) | set(runs["1e-3"])):
        cells = [runs[lr].get(epoch, {}).get("val_error", "-") for lr in ("0.0069", "1e-3")]
        window = next(runs[lr][epoch]["window"] for lr in runs if epoch in runs[lr])
        rows.append([epoch, window, *cells])
    header = ["epoch", "window", "validation error, lr 0.0069 (recipe)", "lr 1e-3"]
    return {"header": header, "rows": rows}


def _plain(value: object) -> object:
    return float(value) if isinstance(value, np.floating) else value


if __name__ == "__main__":
    (HERE / "summary.json").write_text(json.dumps(summary(), indent=1) + "\n")
    (HERE / "variants.json").write_text(json.dumps(variants(), indent=1) + "\n")
    (HERE / "learning-rates.json").write_text(json.dumps(learning_rates(), indent=1) + "\n")
