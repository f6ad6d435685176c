"""docs/studies.md ("How long `quick` takes") quotes the committed measurement of `make
reproduce` (docs/results/reproduce/c1-quick-5min.json, benchmarks/reproduce_time.py): every
number it gives is the file's, at the quoted precision."""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULT = json.loads((ROOT / "docs/results/reproduce/c1-quick-5min.json").read_text())
PAGE = (ROOT / "docs/studies.md").read_text(encoding="utf-8")
# The section with its line breaks as spaces (a quoted phrase may wrap).
SECTION = " ".join(PAGE[PAGE.index("### How long `quick` takes") :].split())


def _steps(block: dict, column: int, *prefixes: str) -> float:
    """The sum of one column of the steps whose names start with one of ``prefixes``."""
    return sum(row[column] for row in block["steps"] if row[0].startswith(prefixes))


def test_the_totals_are_the_files() -> None:
    after, before = RESULT["after"], RESULT["before"]
    for quoted in (
        f"commit `{RESULT['commit']}`",
        f"**{after['cpu_s']:.0f} s of CPU**",
        f"its steps' own {_steps(after, 2, ''):.0f} s",
        f"steps took {before['cpu_s']:.0f} s of CPU",
        f"**{after['wall_s']:.0f} s wall**",
        f"load average {after['load_1min_mean']:.1f}",
        f"{after['load_1min_at_start']:.2f} at its start",
        f"`{after['command']}`",
    ):
        assert quoted in SECTION, quoted
    assert after["cpu_s"] <= 550 and after["jobs"] == 2  # issue 22's budget of CPU
    (earlier,) = RESULT["earlier_runs"]
    for quoted in (
        f"(`{earlier['commit']}`), at load average {earlier['load_1min_mean']:.1f}",
        f"took {earlier['cpu_s']:.0f} s of CPU and {earlier['wall_s']:.0f} s wall",
    ):
        assert quoted in SECTION, quoted


def test_the_quoted_steps_are_the_files() -> None:
    after, before = RESULT["after"], RESULT["before"]
    pairs = {
        "control": (_steps(before, 1, "control"), _steps(after, 2, "control")),
        "peers": (_steps(before, 1, "peers"), _steps(after, 2, "peers")),
    }
    for name, (old, new) in pairs.items():
        quoted = f"{name} steps {old:.0f} -> {new:.0f} s"
        assert quoted in SECTION, quoted


def test_the_table_has_every_step_of_the_run() -> None:
    names = [row[0] for row in RESULT["table"]["rows"]]
    assert names == [row[0] for row in RESULT["after"]["steps"]]
    assert "<!-- table: docs/results/reproduce/c1-quick-5min.json#table -->" in SECTION


def test_the_check_on_main_is_its_file() -> None:
    check = json.loads((ROOT / "docs/results/reproduce/c1-quick-check.json").read_text())
    after = check["after"]
    quoted = (
        f"(`{check['commit']}`, [results/reproduce/c1-quick-check.json]",
        f"(load {after['load_1min_at_start']:.2f} at its start, "
        f"{after['load_1min_mean']:.1f} over the run",
        f"took {after['wall_s']:.0f} s wall and {after['cpu_s']:.0f} s of CPU",
    )
    for phrase in quoted:
        assert phrase in SECTION, phrase
    assert after["wall_s"] <= 300 and after["jobs"] == 2  # issue 22: at most 5 minutes
