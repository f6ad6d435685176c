"""The ``flinn`` command line: parses arguments, calls the library, prints results.

One module per command, each with ``add_parser(subparsers)`` and ``run(args) -> int``;
:mod:`.options` holds the argument types and the options several commands share.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from .._version import __version__
from ..errors import FlinnError
from . import (
    baseline,
    collect,
    control,
    evaluate,
    export,
    predict,
    reproduce,
    simulate,
    systems,
    train,
    tune,
)
from .options import FlinnArgumentParser

__all__ = ["main"]

#: The commands in the order ``flinn --help`` lists them.
COMMANDS = (
    systems,
    simulate,
    baseline,
    train,
    predict,
    evaluate,
    reproduce,
    tune,
    control,
    collect,
    export,
)


def _build_parser() -> argparse.ArgumentParser:
    """The ``flinn`` parser with every command; a command's ``handler`` runs it."""
    parser = FlinnArgumentParser(
        prog="flinn",
        description="Learn feedback linearizations of unknown control-affine systems from data.",
    )
    parser.add_argument("--version", action="version", version=f"flinn {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code (0 ok, 2 a user error, 130 interrupted)."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # what a result file records
    from ..runtime import set_threads

    try:
        set_threads(getattr(args, "threads", None))
        return args.handler(args)
    except FlinnError as exc:
        return _user_error(str(exc))
    except OSError as exc:
        # A full disk, a file-size limit, a missing or unreadable file: the user's to fix.
        return _user_error(_os_error_line(exc))
    except KeyboardInterrupt:
        print("flinn: interrupted", file=sys.stderr)
        return 130


def _user_error(message: str) -> int:
    """Print a user's mistake as one line on stderr; the exit code for it (2)."""
    line = " ".join(message.split()) or "unknown error"
    print(f"flinn: error: {line}", file=sys.stderr)
    return 2


def _os_error_line(exc: OSError) -> str:
    """``cannot write runs/x/last.safetensors: No space left on device`` and the like."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is None:
        return reason
    return f"{exc.filename}: {reason}"
