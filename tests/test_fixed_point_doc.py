"""docs/fixed_point.md quotes its numbers from committed files: every marked table is its
file's rendering, and those files are what benchmarks/fixed_point_table.py computes from the
runs and the gradient diagnosis beside them."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

from flinn.evaluation.report import update_results_tables

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "fixed_point.md"
RESULTS = ROOT / "docs" / "results" / "fixed_point"
TABLES = ("variants", "l1", "gradient-table", "zoh", "one-epoch")


def _table_module():  # noqa: ANN202
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return importlib.import_module("fixed_point_table")
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def test_the_doc_tables_are_their_files() -> None:
    text = DOC.read_text(encoding="utf-8")
    for stem in TABLES:
        assert f"<!-- table: docs/results/fixed_point/{stem}.json -->" in text, stem
    assert update_results_tables(text, ROOT) == text, "docs/fixed_point.md differs from its files"


def test_the_tables_are_computed_from_the_runs() -> None:
    computed = json.loads(json.dumps(_table_module().tables()))
    for stem in TABLES:
        assert json.loads((RESULTS / f"{stem}.json").read_text()) == computed[stem], stem


def test_the_drifts_are_the_runs_own() -> None:
    for row in json.loads((RESULTS / "variants.json").read_text())["rows"]:
        initial, best, last, best_drift, last_drift = row[4:9]
        assert abs(best_drift - (best / initial - 1.0)) <= 1e-12 * max(1.0, abs(best_drift))
        assert abs(last_drift - (last / initial - 1.0)) <= 1e-12 * max(1.0, abs(last_drift))


def test_the_polish_sentences_are_its_table() -> None:
    """Section 4: the drops, the means, the x1 range and the time fractions quoted."""
    table = json.loads((ROOT / "docs/results/fixed_point/polish.json").read_text())
    rows = table["rows"]
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    drops = [f"{100 * (1 - r[4] / r[1]):.1f} %" for r in rows]
    assert f"by {drops[0]}, {drops[1]} and {drops[2]}" in text
    means = [sum(r[k] for r in rows) / len(rows) for k in (1, 4)]
    assert f"(mean {means[0]:.4f} to {means[1]:.4f})" in text
    polished = [x for r in rows for x in r[10:13]]
    assert f"x1 stays {min(polished):.1f}-{max(polished):.1f}x" in text
    shares = [f"{r[6] / r[3]:.2f}x" for r in rows]
    assert f"were {shares[0]}, {shares[1]} and {shares[2]} of each" in text
    assert all(r[4] < r[1] for r in rows) and min(polished) > 1  # better, yet not the target
