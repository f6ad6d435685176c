"""docs/prior.md quotes its numbers from committed files: every marked table is its file's
rendering, and the summary table is what docs/results/prior/summarize.py computes from the
``flinn evaluate`` files beside it."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from flinn.evaluation.report import update_results_tables

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "prior.md"
RESULTS = ROOT / "docs" / "results" / "prior"


def test_the_doc_tables_are_their_files() -> None:
    text = DOC.read_text(encoding="utf-8")
    assert "<!-- table: docs/results/prior/summary.json -->" in text
    assert update_results_tables(text, ROOT) == text, "docs/prior.md differs from its files"


def test_the_summary_is_computed_from_the_evaluations() -> None:
    spec = importlib.util.spec_from_file_location("prior_summary", RESULTS / "summarize.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    stored = json.loads((RESULTS / "summary.json").read_text())
    assert stored == json.loads(json.dumps(module.summary()))
    for row in stored["rows"]:  # the ratios are the quoted errors' own
        assert abs(row[7] - row[4] / row[5]) <= 1e-12 * row[7]
        assert abs(row[8] - row[4] / row[6]) <= 1e-12 * row[8]
