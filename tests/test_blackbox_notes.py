"""docs/blackbox.md quotes the black-box benchmark (benchmarks/blackbox_plant.py) from its
committed result files: every settled fraction, settling time, ratio and offset in its
tables is the file's value at the quoted precision, and each verdict on issue 21's target
(>= 95 % settled, median settling <= 1.5x the model-based law's) follows from its file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
NOTES = (DOCS / "blackbox.md").read_text(encoding="utf-8")
LAWS = {
    "learned": "learned",
    "computed torque": "computed_torque",
    "linear at target": "linear_at_target",
}
RATIOS = {"learned": "settling_median_ratio", "linear_at_target": "linear_settling_median_ratio"}
ROUNDS = {"logs": "round0", "+ collect": "round1"}
FILES = ["reacher.json", "gravity_arm.json", "gravity_arm_tiny.json"]


def _section(name: str) -> str:
    """The notes from the link to ``name`` to the next result file's link."""
    start = NOTES.index(f"(results/blackbox/{name})")
    rest = NOTES[start + 1 :]
    end = rest.find("(results/blackbox/")
    return rest if end < 0 else rest[:end]


def _rows(section: str) -> list[list[str]]:
    """The rows of the first table in ``section``."""
    rows = []
    for line in section.splitlines()[1:]:
        if line.startswith("|"):
            rows.append([cell.strip() for cell in line.strip("|").split("|")])
        elif rows:
            break
    return rows[2:]  # header and rule


def _close(quoted: str, value: float | None) -> bool:
    """``quoted`` is ``value`` written to the digits it shows ("never" for None: a loop
    that never settled)."""
    quoted = quoted.strip()
    if value is None:
        return quoted == "never"
    digits = len(quoted.split(".")[1]) if "." in quoted else 0
    return abs(float(quoted) - value) <= 0.5 * 10.0**-digits + 1e-12


def _result(name: str) -> dict:
    return json.loads((DOCS / "results" / "blackbox" / name).read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", FILES)
def test_the_table_is_the_file(name: str) -> None:
    result = _result(name)
    rows = _rows(_section(name))
    expected = {
        (r, sc, law) for r, key in ROUNDS.items() for sc in result["rounds"][key] for law in LAWS
    }
    assert {(row[0], row[1], row[2]) for row in rows} == expected
    for row in rows:
        entry = result["rounds"][ROUNDS[row[0]]][row[1]]
        metrics = entry[LAWS[row[2]]]
        assert row[3] == f"{metrics['settled_fraction']:.0%}", row
        assert _close(row[4], metrics["settling_time_median_s"]), row
        assert _close(row[5], metrics["settling_time_max_s"]), row
        law = LAWS[row[2]]
        if law == "computed_torque":
            assert row[6] == "1", row
        else:
            assert _close(row[6], entry[RATIOS[law]]), row
        assert row[7] == f"{metrics['offset_max']:.1e}", row  # box widths, 2 digits
        if law != "linear_at_target":  # the reference; the learned law's own integrator
            assert row[8] == "-", row
        else:  # the distance from the computed-torque loops: median / max over the starts
            median, largest = row[8].split(" / ")
            assert _close(median, metrics["deviation"]["median"]), row
            assert _close(largest, metrics["deviation"]["max"]), row


@pytest.mark.parametrize("name", FILES)
def test_the_verdict_on_the_target_follows_from_the_file(name: str) -> None:
    final = _result(name)["rounds"]["round1"].values()
    met = all(
        e["learned"]["settled_fraction"] >= 0.95
        and e["settling_median_ratio"] is not None
        and e["settling_median_ratio"] <= 1.5
        for e in final
    )
    section = _section(name)
    assert ("**meets** the target" in section) == met
    assert ("**misses** the target" in section) == (not met)
