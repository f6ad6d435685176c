"""What the commands write: the check of an output file before any work, JSON results, and
progress bars on stderr."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from ..errors import FlinnError

__all__ = ["check_out", "progress", "write_json"]


def check_out(
    args: argparse.Namespace,
    path: str | None,
    option: str = "--out",
    inputs: dict[str, str | None] | None = None,
) -> None:
    """The one rule for a file a command writes (:mod:`flinn.output_paths`), before any work."""
    from ..output_paths import check_output_file

    if path is not None:
        check_output_file(path, option, inputs=inputs, force=getattr(args, "force", False))


def write_json(path: Path, payload: dict) -> None:
    """``payload`` as indented JSON at ``path`` (``--json``), written atomically."""
    from ..atomic import atomic_write_text

    if Path(path).is_dir():
        raise FlinnError(f"--json {path} is a folder: give the name of the file to write")
    atomic_write_text(path, json.dumps(payload, indent=2) + "\n")


@contextlib.contextmanager
def progress(total: int, desc: str, enabled: bool = True) -> Iterator[Callable[[int], None]]:
    """A tqdm bar on stderr; yields ``done(count)``, to call with the count finished so far."""
    from tqdm import tqdm

    with tqdm(
        total=total, desc=desc, unit="traj", file=sys.stderr, leave=False, disable=not enabled
    ) as bar:
        yield lambda done: bar.update(done - bar.n)
