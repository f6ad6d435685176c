"""Re-render every generated part of the docs from the committed files: the result tables of
README.md and docs/*.md (each after its ``<!-- kind: PATH -->`` mark) and the command-line
reference of docs/cli.md. ``tests/test_readme.py`` and ``tests/test_cli_reference.py`` fail
until this has been run after a result file or a flag changes.

Run from the repository root: ``python docs/refresh.py``.
"""

from __future__ import annotations

import re
from pathlib import Path

from flinn.cli.reference import cli_reference
from flinn.evaluation.report import update_results_tables

ROOT = Path(__file__).resolve().parents[1]
#: The generated reference sits between these two marks of docs/cli.md.
CLI_MARKS = re.compile(r"(<!-- cli-reference -->\n\n).*?(\n\n<!-- /cli-reference -->)", re.S)


def pages() -> list[Path]:
    """README.md and every docs page."""
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def with_cli_reference(text: str) -> str:
    """``text`` (docs/cli.md) with the reference between its marks rendered afresh."""
    return CLI_MARKS.sub(lambda m: m.group(1) + cli_reference() + m.group(2), text)


def main() -> None:
    """Rewrite each page whose generated parts are out of date, and say which."""
    for page in pages():
        text = page.read_text(encoding="utf-8")
        fresh = with_cli_reference(update_results_tables(text, ROOT))
        if fresh != text:
            page.write_text(fresh, encoding="utf-8")
            print(f"updated {page.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
