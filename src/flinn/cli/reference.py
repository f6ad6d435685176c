"""The command-line reference of ``docs/cli.md``, rendered from the live parser.

``python -m flinn.cli.reference`` prints it; ``docs/refresh.py`` writes it into
``docs/cli.md`` between its ``<!-- cli-reference -->`` marks, and a test checks that the page
still is what the parser says, so a new flag cannot be left out of the docs.
"""

from __future__ import annotations

import argparse

__all__ = ["cli_reference"]


def cli_reference() -> str:
    """Every ``flinn`` command with its one-line help, description, option groups and a
    table of its arguments (flag, argument, meaning), as markdown."""
    from . import _build_parser

    parser = _build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help or "" for a in sub._choices_actions}
    return "\n\n".join(_command(name, helps[name], p) for name, p in sub.choices.items())


def _command(name: str, summary: str, parser: argparse.ArgumentParser) -> str:
    """One command's section: heading, summary, description, exclusive groups, table."""
    lines = [f"### flinn {name}", "", _sentence(summary)]
    if parser.description:
        lines += ["", " ".join(parser.description.split())]
    for group in parser._mutually_exclusive_groups:
        names = ", ".join(f"`{_flag(a)}`" for a in group._group_actions)
        lines += ["", f"{'Exactly' if group.required else 'At most'} one of {names}."]
    actions = [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]
    if not actions:
        return "\n".join([*lines, "", "No options."])
    lines += ["", "| option | argument | meaning |", "|---|---|---|"]
    for action in actions:
        meaning = " ".join((action.help or "").split()).replace("|", "\\|")
        if action.required and action.option_strings:
            meaning = f"(required) {meaning}"
        cells = (f"`{_flag(action)}`", _argument(action), meaning)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _flag(action: argparse.Action) -> str:
    """The option's spellings (``--out``), or a positional argument's name."""
    return ", ".join(action.option_strings) if action.option_strings else action.dest


def _argument(action: argparse.Action) -> str:
    """What the option takes, as ``--help`` writes it (``S [S ...]``; empty for a switch)."""
    if action.nargs == 0:
        return ""
    if action.metavar is not None:
        meta = str(action.metavar)
    elif action.choices is not None:
        meta = "{" + ",".join(str(c) for c in action.choices) + "}"
    else:
        meta = action.dest.upper() if action.option_strings else action.dest
    shapes = {None: meta, "?": f"[{meta}]", "*": f"[{meta} ...]", "+": f"{meta} [{meta} ...]"}
    nargs = action.nargs
    text = shapes[nargs] if nargs in shapes else " ".join([meta] * int(nargs))  # type: ignore[arg-type]
    return f"`{text}`"


def _sentence(text: str) -> str:
    """``text`` with a capital and a full stop."""
    text = " ".join(text.split())
    return text[:1].upper() + text[1:] + ("" if text.endswith(".") else ".")


if __name__ == "__main__":
    print(cli_reference())
