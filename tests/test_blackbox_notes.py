"""docs/blackbox.md quotes the Reacher-v5 benchmark from its committed result file: every
settled fraction, settling time, ratio and offset in its table is the file's value at the
quoted precision, and the verdict on issue 21's target follows from the file."""

from __future__ import annotations

import json
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"
NOTES = (DOCS / "blackbox.md").read_text(encoding="utf-8")
RESULT = json.loads((DOCS / "results" / "blackbox" / "reacher.json").read_text(encoding="utf-8"))
LAWS = {"learned": "learned", "computed torque": "computed_torque"}
ROUNDS = {"open-loop logs": "round0", "+ one collect round": "round1"}


def _rows() -> list[list[str]]:
    """The rows of the first table after the link to the result file."""
    start = NOTES.index("(results/blackbox/reacher.json)")
    rows = []
    for line in NOTES[start:].splitlines()[1:]:
        if line.startswith("|"):
            rows.append([cell.strip() for cell in line.strip("|").split("|")])
        elif rows:
            break
    return rows[2:]  # header and rule


def _close(quoted: str, value: float) -> bool:
    """``quoted`` is ``value`` written to the digits it shows."""
    quoted = quoted.strip()
    digits = len(quoted.split(".")[1]) if "." in quoted else 0
    return abs(float(quoted) - value) <= 0.5 * 10.0**-digits + 1e-12


def test_the_table_is_the_file() -> None:
    rows = _rows()
    assert {(row[0], row[1]) for row in rows} == {(r, law) for r in ROUNDS for law in LAWS}
    for row in rows:
        entry = RESULT["rounds"][ROUNDS[row[0]]]
        metrics = entry[LAWS[row[1]]]
        assert row[2] == f"{metrics['settled_fraction']:.0%}", row
        assert _close(row[3], metrics["settling_time_median_s"]), row
        assert _close(row[4], metrics["settling_time_max_s"]), row
        if LAWS[row[1]] == "learned":
            assert _close(row[5], entry["settling_median_ratio"]), row
        else:
            assert row[5] == "1", row
        assert row[6] == f"{metrics['offset_max']:.1e}", row  # box widths, 2 digits


def test_the_verdict_on_the_target_follows_from_the_file() -> None:
    final = RESULT["rounds"]["round1"]
    met = final["learned"]["settled_fraction"] >= 0.95 and final["settling_median_ratio"] <= 1.5
    assert ("**meets** the target" in NOTES) == met
    assert ("**misses** the target" in NOTES) == (not met)
