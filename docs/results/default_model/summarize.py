"""The issue-21 targets, checked on every measured candidate (docs/default_model.md).

Reads every ``NAME-a5-A5-seedSEED.json`` that ``measure.py`` wrote in this folder and writes
``summary.json``: one row per file, as a ``{"header", "rows"}`` table (flinn's
``<!-- table: -->`` format), with the worst figure over the two regulation scenarios (the
origin and x_eq) of each target, and whether the candidate meets the closed-loop targets
and the open-loop one.

Targets (issue 21): settled >= 95 % of the 20 loops; median settling time <= 1.5x the exact
model's feedback linearization; offset (the largest over the loops) <= 0.2 % of the box
(C1) or <= 2x the exact law's own (C3); and, open loop on the 50 fresh test trajectories,
the learned mean |error| below the analytic baseline's at 0.5, 1 and 2 s on every state.

The same table for ``flinn train``'s default since the control model (``measure.py NAME
default ...``: the predictor judged open loop, its control model closed loop), over the
records in ``control_model/`` (``NAME-seedSEED.json``), goes to ``control_model/summary.json``;
that of each data design tried for C1's default run (``c1_data/DESIGN/``: ``default``, the
predictor on 300 runs of 0.2 s and the control model on the paper's set; ``short_only``, both
on the short runs; ``mixed``, both on 15 runs of 2 s plus 150 of 0.2 s) to
``c1_data/DESIGN/summary.json``.

Run: ``python docs/results/default_model/summarize.py``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: The records of the default with its control model.
CONTROL_MODEL = HERE / "control_model"
#: The records of the data designs tried for C1's default run, one folder per design.
C1_DATA = HERE / "c1_data"
C1_DESIGNS = ("default", "short_only", "mixed")
#: The regulation scenarios the closed-loop targets name.
SCENARIOS = ("origin", "equilibrium")
#: The open-loop horizons (s) where the model must beat the analytic baseline.
HORIZONS = (0.5, 1.0, 2.0)
SETTLED, SETTLING_RATIO, C1_OFFSET, EXACT_OFFSET_FACTOR = 0.95, 1.5, 0.002, 2.0
HEADER = (
    "system",
    "a5",
    "seed",
    "settled (min)",
    "settling median / exact (max)",
    "offset max (box)",
    "offset / its limit (max)",
    "learned / analytic at 0.5-2 s (max)",
    "closed loop",
    "open loop",
)
_NAME = re.compile(r"^(c\d)-a5-([0-9.e-]+)-seed(\d+)\.json$")
_CONTROL_NAME = re.compile(r"^(c\d)-seed(\d+)\.json$")


def record_files(folder: Path = HERE) -> list[Path]:
    """The measured candidates in ``folder``, ordered by system, a5 and seed."""

    def key(path: Path) -> tuple[str, float, int]:
        name, a5, seed = _NAME.match(path.name).groups()  # type: ignore[union-attr]
        return name, float(a5), int(seed)

    return sorted((p for p in folder.glob("*.json") if _NAME.match(p.name)), key=key)


def control_model_files(folder: Path = CONTROL_MODEL) -> list[Path]:
    """The records of the default with its control model, ordered by system and seed."""

    def key(path: Path) -> tuple[str, int]:
        name, seed = _CONTROL_NAME.match(path.name).groups()  # type: ignore[union-attr]
        return name, int(seed)

    return sorted((p for p in folder.glob("*.json") if _CONTROL_NAME.match(p.name)), key=key)


def verdict(record: dict) -> dict:
    """The worst figure of each target over the regulation scenarios, and pass/fail."""
    scenarios = [record["closed_loop"]["scenarios"][s] for s in SCENARIOS]
    settled = min(s["learned"]["settled_fraction"] for s in scenarios)
    ratios = [s["learned_vs_exact"].get("settling_time_median") for s in scenarios]
    ratio = None if None in ratios else max(ratios)
    offsets = [s["learned"]["offset_max"] for s in scenarios]
    if record["system"] == "c1":
        limits = [C1_OFFSET] * len(scenarios)
    else:
        limits = [EXACT_OFFSET_FACTOR * s["analytic_exact"]["offset_max"] for s in scenarios]
    offset_ratio = max(o / lim for o, lim in zip(offsets, limits, strict=True))
    closed = (
        settled >= SETTLED and ratio is not None and ratio <= SETTLING_RATIO and offset_ratio <= 1
    )
    worst_open = open_loop_worst(record["open_loop"])
    return {
        "settled": settled,
        "settling_ratio": ratio,
        "offset": max(offsets),
        "offset_to_limit": offset_ratio,
        "open_loop_worst": worst_open,
        "closed_loop_met": closed,
        "open_loop_met": worst_open < 1.0,
    }


def open_loop_worst(evaluation: dict) -> float:
    """The largest learned / analytic mean |error| over the states at :data:`HORIZONS`."""
    horizons = evaluation["horizons"]
    learned, analytic = evaluation["learned"], evaluation["analytic"]
    return max(
        le / an
        for h in HORIZONS
        for le, an in zip(
            learned["mean_abs_error"][horizons.index(h)],
            analytic["mean_abs_error"][horizons.index(h)],
            strict=True,
        )
    )


def summary(files: list[Path]) -> dict:
    """The ``{"header", "rows"}`` table of :func:`verdict` over ``files``."""
    rows = []
    for path in files:
        record = json.loads(path.read_text(encoding="utf-8"))
        v = verdict(record)
        rows.append(
            [
                record["system"],
                record["a5"],
                record["seed"],
                v["settled"],
                "never" if v["settling_ratio"] is None else v["settling_ratio"],
                v["offset"],
                v["offset_to_limit"],
                v["open_loop_worst"],
                "met" if v["closed_loop_met"] else "missed",
                "met" if v["open_loop_met"] else "missed",
            ]
        )
    return {"header": list(HEADER), "rows": rows}


if __name__ == "__main__":
    for out, files in (
        (HERE / "summary.json", record_files()),
        (CONTROL_MODEL / "summary.json", control_model_files()),
        *(
            (C1_DATA / d / "summary.json", control_model_files(C1_DATA / d))
            for d in C1_DESIGNS
        ),
    ):
        out.write_text(json.dumps(summary(files), indent=1) + "\n", encoding="utf-8")
        print(f"wrote {out}")
