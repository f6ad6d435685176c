"""A minimal TOML writer for flinn's configs (tables of scalars and flat lists).

Reading uses the standard library's ``tomllib`` (``tomli`` before Python 3.11); the
standard library has no writer, and flinn's configs need only this small subset.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["dumps", "load_toml"]


def _string(s: str) -> str:
    """A TOML basic string. Not ``json.dumps``: it writes characters beyond the BMP as
    surrogate pairs and DEL raw, neither of which TOML accepts."""
    out = []
    for ch in s:
        code = ord(ch)
        if ch in '"\\':
            out.append("\\" + ch)
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04x}")
        elif 0xD800 <= code <= 0xDFFF:
            raise TypeError("cannot write a lone surrogate to TOML")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps(data: Mapping[str, Any], comments: Mapping[str, str] | None = None) -> str:
    """TOML text for a mapping of scalars, lists and one level of sub-tables.

    ``None`` values are written as commented-out keys (TOML has no null).
    ``comments`` maps a table name to a comment line written above it.
    """
    comments = comments or {}
    lines: list[str] = []
    tables = {k: v for k, v in data.items() if isinstance(v, Mapping)}
    for key, value in data.items():
        if key not in tables:
            lines.append(f"# {key} = (unset)" if value is None else f"{key} = {_value(value)}")
    for name, table in tables.items():
        lines.append("")
        if name in comments:
            lines.append(f"# {comments[name]}")
        lines.append(f"[{name}]")
        for key, value in table.items():
            if isinstance(value, Mapping):
                raise TypeError(f"nested table {name}.{key} is not supported")
            lines.append(f"# {key} = (unset)" if value is None else f"{key} = {_value(value)}")
    return "\n".join(lines).lstrip("\n") + "\n"


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file into a dict."""
    with open(path, "rb") as fh:
        return tomllib.load(fh)
