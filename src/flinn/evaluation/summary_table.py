"""The README's summary of results: a table whose every number is looked up in a committed
result file when the table is rendered, never typed.

A summary is a JSON spec (``docs/results/summary.json``)::

    {"files": {"c1": "docs/results/c1-paper/metrics.json",
               "c1-loop": "docs/results/control/c1-*-seed*.json"},
     "header": ["result", "flinn", "compared with", "more"],
     "rows": [["C1, x1 at 1 s", "{c1#long_horizon.learned.mean_abs_error.2.0}", ...]]}

Each cell is text in which ``{NAME#a.b.0}`` is replaced by the number at keys ``a``, ``b``,
``0`` (list indices as integers) of the file ``files[NAME]`` (a path relative to the
repository root), formatted by :func:`flinn.evaluation.report.fmt`. Over a glob of several
files, ``{mean:NAME#keys}`` is ``mean +- std``, ``{min:...}`` and ``{max:...}`` the extremes
and ``{count:NAME}`` the number of files. Adding a result is adding a row.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FlinnError

__all__ = ["SummaryError", "summary_table"]

#: ``{NAME#keys}``, ``{OP:NAME#keys}`` or ``{count:NAME}`` inside a cell.
_PLACE = re.compile(r"\{(?:(mean|min|max|count):)?([\w.-]+)(?:#([\w.-]+))?\}")


class SummaryError(FlinnError):
    """A summary cell names a file, a key or an operation that is not there."""


def summary_table(spec: dict[str, Any], root: str | Path) -> str:
    """The summary ``spec`` (see the module docstring) as one markdown table.

    Raises:
        SummaryError: a cell names an unknown file alias, a glob that matches no file, a key
            missing from its file, or a value that is not a number.
    """
    from .report import fmt  # report imports this module for its renderer

    files = {name: _paths(pattern, Path(root)) for name, pattern in spec["files"].items()}

    def value(match: re.Match[str]) -> str:
        op, name, keys = match.group(1), match.group(2), match.group(3)
        if name not in files:
            raise SummaryError(f"summary cell {match.group(0)}: no file named {name!r}")
        paths = files[name]
        if op == "count":
            return str(len(paths))
        numbers = [_number(path, keys or "", match.group(0)) for path in paths]
        if op is None:
            if len(numbers) != 1:
                raise SummaryError(f"summary cell {match.group(0)}: {name} is {len(numbers)} files")
            return fmt(numbers[0])
        a = np.asarray(numbers, dtype=np.float64)
        if op == "mean":
            return f"{fmt(float(a.mean()))} +- {fmt(float(a.std()))}"
        return fmt(float(a.min() if op == "min" else a.max()))

    lines = ["| " + " | ".join(spec["header"]) + " |", "|" + "---|" * len(spec["header"])]
    for row in spec["rows"]:
        if len(row) != len(spec["header"]):
            columns = len(spec["header"])
            raise SummaryError(f"summary row {row[0]!r}: {len(row)} cells for {columns} columns")
        lines.append("| " + " | ".join(_PLACE.sub(value, cell) for cell in row) + " |")
    return "\n".join(lines)


def _paths(pattern: str, root: Path) -> list[Path]:
    """The committed files that ``pattern`` (a path or a glob, relative to ``root``) names,
    sorted."""
    paths = sorted(root.glob(pattern)) if any(c in pattern for c in "*?[") else [root / pattern]
    if not paths or not all(p.is_file() for p in paths):
        raise SummaryError(f"summary file {pattern!r}: no such file under {root}")
    return paths


def _number(path: Path, keys: str, cell: str) -> float:
    """The number at dotted ``keys`` of the JSON file ``path`` (integers index lists)."""
    data: Any = json.loads(path.read_text(encoding="utf-8"))
    for key in keys.split(".") if keys else ():
        try:
            data = data[int(key)] if isinstance(data, list) else data[key]
        except (KeyError, IndexError, ValueError, TypeError):
            raise SummaryError(f"summary cell {cell}: {path.name} has no {keys!r}") from None
    if isinstance(data, bool) or not isinstance(data, (int, float)):
        raise SummaryError(f"summary cell {cell}: {keys!r} of {path.name} is not a number")
    return float(data)
