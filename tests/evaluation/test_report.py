"""The report renders from metrics.json alone: each committed report is its metrics' rendering."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flinn.evaluation.report import render_blocks, write_report

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"
REPORTS = sorted(
    p.parent for p in RESULTS.rglob("report.md") if (p.parent / "metrics.json").is_file()
)


def test_committed_reports_are_found() -> None:
    assert len(REPORTS) >= 5, REPORTS


@pytest.mark.parametrize("folder", REPORTS, ids=lambda p: str(p.relative_to(RESULTS)))
def test_committed_report_is_its_metrics_rendering(folder: Path, tmp_path: Path) -> None:
    metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    write_report(tmp_path, metrics)
    assert (tmp_path / "report.md").read_text(encoding="utf-8") == (folder / "report.md").read_text(
        encoding="utf-8"
    )


def test_sections_follow_the_studies_present() -> None:
    metrics = json.loads((RESULTS / "c1-paper" / "metrics.json").read_text(encoding="utf-8"))
    full = [blk.text for blk in render_blocks(metrics) if blk.kind == "h2"]
    del metrics["noise"], metrics["l4"]
    fewer = [blk.text for blk in render_blocks(metrics) if blk.kind == "h2"]
    assert any(t.startswith("Noise study") for t in full)
    assert not any(t.startswith(("Noise study", "L4 study")) for t in fewer)
    assert len(fewer) == len(full) - 2
