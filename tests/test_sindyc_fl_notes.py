"""docs/sindyc_fl.md quotes its closed-loop table from the committed `flinn control --json`
files: every row is the file's value at the quoted precision, and every quoted fit detail
(inputs pruned, library) is the file's."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"
RESULTS = DOCS / "results" / "sindyc_fl"
NOTES = (DOCS / "sindyc_fl.md").read_text(encoding="utf-8")
FILES = ("c1.json", "c3.json")


def _table_module():  # noqa: ANN202
    spec = importlib.util.spec_from_file_location("sindyc_fl_table", RESULTS / "table.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_table_is_the_files() -> None:
    quoted = [line for line in NOTES.splitlines() if re.match(r"\| c[13] \|", line)]
    table = _table_module()
    expected = [row for name in FILES for row in table.rows(name)]
    assert quoted == expected
    assert len(quoted) == 2 * 3 * 4  # two systems, three scenarios, four controllers


def test_the_quoted_fits_are_the_files() -> None:
    for name in FILES:
        result = json.loads((RESULTS / name).read_text(encoding="utf-8"))
        fit = result["peer_fits"]["sindyc-fl"]
        system = result["system"].upper()
        states = ", ".join(f"x{i + 1}'" for i, _ in fit["input_pruned"])
        quoted = f"{system}: {fit['trajectories']} training trajectories, u pruned from {states}"
        assert quoted in NOTES, quoted
