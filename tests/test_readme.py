"""The README's result tables are rendered from committed metrics.json files, never typed."""

from __future__ import annotations

import json
import re
from pathlib import Path

from flinn.evaluation.report import fmt, results_table, update_results_tables

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_readme_tables_match_their_metrics_files() -> None:
    text = README.read_text(encoding="utf-8")
    marks = re.findall(r"<!-- results: (\S+) -->", text)
    assert marks, "the README shows results: each table needs its <!-- results: PATH --> mark"
    for path in marks:
        assert (ROOT / path).is_file(), f"{path} is not committed"
    assert update_results_tables(text, ROOT) == text, "README tables differ from metrics.json"


def test_results_table_shows_the_stored_numbers(tmp_path: Path) -> None:
    metrics = {
        "state_names": ["x1"],
        "horizons": [0.5],
        "long_horizon": {
            "learned": {"mean_abs_error": [[0.123456]]},
            "analytic": {"mean_abs_error": [[7.0]]},
        },
    }
    table = results_table(metrics)
    assert table.splitlines()[2] == f"| {fmt(0.5)} | {fmt(0.123456)} | {fmt(7.0)} |"
    (tmp_path / "m.json").write_text(json.dumps(metrics))
    stale = "intro\n<!-- results: m.json -->\n\n| stale |\n|---|\n\nafter\n"
    fresh = update_results_tables(stale, tmp_path)
    assert fresh == f"intro\n<!-- results: m.json -->\n\n{table}\n\nafter\n"
