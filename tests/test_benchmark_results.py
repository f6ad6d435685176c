"""benchmarks/RESULTS.md: the tables that quote committed result files match those files."""

from __future__ import annotations

import json
import re
import statistics
from pathlib import Path

from flinn.evaluation.report import update_results_tables

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(r"<!-- accuracy-variants: (\S+) -->\n\n((?:\|.*\|\n)+)")


def _ratio_cells(result: dict) -> list[str]:
    """Learned / analytic mean |error| per horizon, states joined by " / " (2 decimals)."""
    learned = result["learned"]["mean_abs_error"]
    analytic = result["analytic"]["mean_abs_error"]
    return [
        " / ".join(f"{a / b:.2f}" for a, b in zip(row_l, row_a, strict=True))
        for row_l, row_a in zip(learned, analytic, strict=True)
    ]


def test_the_accuracy_variants_table_is_its_files() -> None:
    match = MARKER.search((ROOT / "benchmarks" / "RESULTS.md").read_text())
    assert match, "the accuracy-variants table is missing"
    folder = ROOT / match.group(1)
    rows = match.group(2).strip().splitlines()[2:]  # after the header and the rule
    files = sorted(folder.glob("*.json"))
    assert len(rows) == len(files) > 0
    for row, path in zip(rows, files, strict=True):
        cells = [c.strip() for c in row.strip("|").split("|")]
        result = json.loads(path.read_text())
        assert cells[0] == path.stem
        assert result["horizons"] == [0.1, 0.5, 1.0, 2.0]
        assert cells[1:] == _ratio_cells(result)


def test_the_stored_tables_are_their_files() -> None:
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    marks = re.findall(r"<!-- table: (\S+) -->", text)
    assert marks, "RESULTS.md quotes its diagnosis tables through <!-- table: PATH --> marks"
    for path in marks:
        assert (ROOT / path).is_file(), f"{path} is not committed"
    assert update_results_tables(text, ROOT) == text, "RESULTS.md tables differ from their files"


def test_the_quoted_peer_search_times_are_their_files() -> None:
    """Section 10's SINDYc search seconds, before and after, are the reproductions' own."""
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    section = text[text.index("## 10. SINDYc's fit") :]
    for run in ("c2-paper", "c2-peers-rerun", "c3-paper"):
        models = json.loads((ROOT / "docs" / "results" / run / "metrics.json").read_text())
        for peer in ("sindyc", "sindyc-discrete"):
            seconds = models["peers"]["models"][peer]["selection_seconds"]
            assert f"| {seconds:,.0f} s |" in section, (run, peer)


def test_the_quoted_bf16_summary_is_its_file() -> None:
    """Section 4's bf16 mean +- std and its range of losses are the table file's."""
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    table = json.loads((ROOT / "docs/results/accuracy/bf16/c1-emulated.json").read_text())
    fp32 = [row[1] for row in table["rows"]]
    bf16 = [row[2] for row in table["rows"]]
    ratios = [b / f for b, f in zip(bf16, fp32, strict=True)]
    quoted = (
        f"mean {statistics.mean(bf16):.4f} +- {statistics.stdev(bf16):.4f} against "
        f"{statistics.mean(fp32):.4f} +- {statistics.stdev(fp32):.4f}"
    )
    flat = " ".join(text.split())
    assert quoted in flat
    low, high = round(100 * (min(ratios) - 1)), round(100 * (max(ratios) - 1))
    assert f"Every seed ends {low}-{high} % worse" in flat
