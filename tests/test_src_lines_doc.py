"""docs/src_lines.md's tables are benchmarks/src_lines.py's: the "now" numbers are the working
tree's always, and the whole page is the script's output where git holds the base commit."""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "src_lines.md"
BASE = "c88fdcc"  # issue 22 was filed here (its 22,071 lines)
REDO = f"after a change to src/flinn, run: python benchmarks/src_lines.py {BASE} --doc {DOC.name}"


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("src_lines", ROOT / "benchmarks" / "src_lines.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _block() -> str:
    text = DOC.read_text(encoding="utf-8")
    found = re.search(r"<!-- src-lines -->\n(.*?)<!-- /src-lines -->", text, re.DOTALL)
    assert found, "docs/src_lines.md has lost its <!-- src-lines --> marks"
    return found.group(1)


def _row(block: str, label: str) -> tuple[int, int]:
    found = re.search(rf"^\| {re.escape(label)} \| ([\d,]+) \| ([\d,]+) \|$", block, re.MULTILINE)
    assert found, f"no row {label!r}"
    return int(found.group(1).replace(",", "")), int(found.group(2).replace(",", ""))


def _total(counts: dict[str, tuple[int, int]]) -> tuple[int, int]:
    return sum(c[0] for c in counts.values()), sum(c[1] for c in counts.values())


def test_the_now_numbers_are_the_working_trees() -> None:
    script, block = _script(), _block()
    now = script.tree_counts(ROOT)
    features = {p: c for p, c in now.items() if script.feature_of(p) is not None}
    old = {p: c for p, c in now.items() if p not in features}
    assert _row(block, "now") == _total(now), REDO
    assert _row(block, "now, in feature modules of other issues") == _total(features), REDO
    assert _row(block, "now, without those: the code that existed at filing") == _total(old), REDO
    for path, (lines, non_blank) in features.items():
        assert f"| `{path}` | {script.feature_of(path)} | {lines:,} | {non_blank:,} |" in block
    assert len(features) >= 20  # the plants, MPC, prior and output-rule modules are there


def _git_has_base() -> bool:
    if shutil.which("git") is None:
        return False
    probe = ["git", "-C", str(ROOT), "cat-file", "-e", f"{BASE}^{{commit}}"]
    return subprocess.run(probe, capture_output=True).returncode == 0


@pytest.mark.skipif(not _git_has_base(), reason=f"no git history holding {BASE}")
def test_the_whole_page_is_the_scripts_output_at_the_base() -> None:
    script = _script()
    then = script.base_counts(ROOT, BASE)
    assert _total(then)[0] == 22_071  # the issue's own count
    assert _block() == script.render(BASE, then, script.tree_counts(ROOT)), REDO


def test_a_new_module_must_be_classified() -> None:
    script = _script()
    then = {"src/flinn/a.py": (1, 1)}
    now = {"src/flinn/a.py": (1, 1), "src/flinn/new_feature.py": (5, 4)}
    with pytest.raises(ValueError, match="new_feature.py"):
        script.render(BASE, then, now)
    assert script.line_counts("a\n\n  \nb\n") == (4, 2)
