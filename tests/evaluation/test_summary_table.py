"""The README's summary table looks every number up in its result files when rendered."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flinn.evaluation.report import fmt, update_results_tables
from flinn.evaluation.summary_table import SummaryError, summary_table


@pytest.fixture
def root(tmp_path: Path) -> Path:
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "one.json").write_text(json.dumps({"e": [[0.123456, 2.0]], "n": "x"}))
    for seed, value in enumerate([1.0, 3.0]):
        (tmp_path / "r" / f"loop-seed{seed}.json").write_text(json.dumps({"s": {"v": value}}))
    return tmp_path


def spec(*cells: str) -> dict:
    files = {"one": "r/one.json", "loops": "r/loop-seed*.json"}
    return {"files": files, "header": [f"c{i}" for i in range(len(cells))], "rows": [list(cells)]}


def test_cells_are_looked_up_formatted_and_aggregated(root: Path) -> None:
    cells = ("a {one#e.0.0} b", "{mean:loops#s.v}", "{min:loops#s.v}/{max:loops#s.v}")
    table = summary_table(spec(*cells, "{count:loops}"), root)
    assert table.splitlines() == [
        "| c0 | c1 | c2 | c3 |",
        "|---|---|---|---|",
        f"| a {fmt(0.123456)} b | 2 +- 1 | 1/3 | 2 |",
    ]


@pytest.mark.parametrize(
    ("cell", "message"),
    [
        ("{nope#e}", "no file named 'nope'"),
        ("{one#e.5.0}", "one.json has no 'e.5.0'"),
        ("{one#n}", "'n' of one.json is not a number"),
        ("{loops#s.v}", "loops is 2 files"),
    ],
)
def test_a_cell_that_names_nothing_is_refused(root: Path, cell: str, message: str) -> None:
    with pytest.raises(SummaryError, match=message):
        summary_table(spec(cell), root)


def test_a_glob_that_matches_no_file_is_refused(root: Path) -> None:
    with pytest.raises(SummaryError, match="no such file"):
        summary_table({"files": {"x": "r/none-*.json"}, "header": ["a"], "rows": [["1"]]}, root)


def test_a_summary_mark_is_re_rendered_from_its_spec(root: Path) -> None:
    (root / "summary.json").write_text(json.dumps(spec("{one#e.0.1}")))
    stale = "<!-- summary: summary.json -->\n\n| c0 |\n|---|\n| 7 |\n"
    fresh = update_results_tables(stale, root)
    assert fresh == "<!-- summary: summary.json -->\n\n| c0 |\n|---|\n| 2 |\n"
