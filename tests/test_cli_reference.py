"""docs/cli.md's reference is the live parser's, and every ``flinn`` command line shown in
the README and the docs pages parses with today's flags."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from flinn.cli import _build_parser
from flinn.cli.reference import cli_reference

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_the_cli_page_holds_the_live_reference() -> None:
    text = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    found = re.search(r"<!-- cli-reference -->\n\n(.*?)\n\n<!-- /cli-reference -->", text, re.S)
    assert found, "docs/cli.md needs its <!-- cli-reference --> marks"
    assert found.group(1) == cli_reference(), "docs/cli.md is stale: run python docs/refresh.py"


def test_the_reference_names_every_command_and_flag() -> None:
    reference = cli_reference()
    sub = next(a for a in _build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert len(sub.choices) >= 11
    for name, parser in sub.choices.items():
        section = reference.split(f"### flinn {name}\n", 1)[1].split("\n### ", 1)[0]
        for action in parser._actions:
            for flag in action.option_strings:
                if flag not in ("-h", "--help"):
                    assert f"`{flag}`" in section, f"flinn {name} {flag} is not in the reference"


def _command_lines(text: str) -> list[str]:
    """The ``flinn ...`` commands of the page's bash blocks (continuations joined, comments
    dropped; ``torchrun ... -m flinn`` counts as ``flinn``)."""
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if "-m" in words and "flinn" in words:
                words = words[words.index("flinn") :]
            if words[:1] == ["flinn"]:
                lines.append(shlex.join(words))
    return lines


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_shown_command_parses(page: Path) -> None:
    parser = _build_parser()
    for line in _command_lines(page.read_text(encoding="utf-8")):
        try:
            parser.parse_args(shlex.split(line)[1:])
        except SystemExit:
            pytest.fail(f"{page.name}: {line!r} does not parse with today's flags")


def test_a_stale_command_is_caught() -> None:
    page = "```bash\nflinn train --data a.csv \\\n    --epocs 3   # a typo\n```\n"
    (line,) = _command_lines(page)
    with pytest.raises(SystemExit):
        _build_parser().parse_args(shlex.split(line)[1:])
