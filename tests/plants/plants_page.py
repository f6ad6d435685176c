"""What the tests of docs/plants.md's worked runs read: one section of the page (as written,
and with its whitespace folded to single spaces) and the JSON files of its results folder."""

from __future__ import annotations

import json
import re
from pathlib import Path

DOCS = Path(__file__).resolve().parents[2] / "docs"


def section(heading: str) -> tuple[str, str]:
    """The section of docs/plants.md whose heading starts ``## heading``, up to the next
    ``## ``: as written, and folded to one line."""
    page = (DOCS / "plants.md").read_text(encoding="utf-8")
    text = page.split(f"## {heading}", 1)[1].split("\n## ", 1)[0]
    return text, re.sub(r"\s+", " ", text)


def load(folder: str, name: str) -> dict:
    """The JSON file ``name`` of docs/results/plants/``folder``."""
    return json.loads((DOCS / "results" / "plants" / folder / name).read_text(encoding="utf-8"))
