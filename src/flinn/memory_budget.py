"""One size guard for every command: a request whose arrays would not fit in this machine's
memory is refused before any work, in one line, instead of being killed by the kernel.
"""

from __future__ import annotations

import math
import os

from .errors import ArgumentError, FlinnError

__all__ = ["machine_memory", "require_fits", "trajectory_bytes"]

#: A request may use at most this fraction of the machine's physical memory.
FRACTION = 0.5
#: The arrays of a simulation are kept about this many times over (states, measured states,
#: inputs, the stacked copies a Dataset and a file write make).
COPIES = 3


def machine_memory() -> int | None:
    """Bytes of physical memory, or None where the OS does not say."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def trajectory_bytes(trajectories: float, duration: float, dt: float, width: int) -> float:
    """Bytes of ``trajectories`` runs of ``duration`` s sampled every ``dt`` s, ``width``
    float64 numbers a sample (states, inputs, time), kept :data:`COPIES` times; inf for a
    size that does not make sense as a number."""
    try:
        samples = float(trajectories) * (float(duration) / float(dt) + 1.0)
    except (TypeError, ValueError, OverflowError, ZeroDivisionError):
        return math.inf
    value = samples * int(width) * 8 * COPIES
    return value if math.isfinite(value) else math.inf


def require_fits(
    needed: float, what: str, advice: str, error: type[FlinnError] = ArgumentError
) -> None:
    """Raise ``error`` (one line) when ``needed`` bytes are over :data:`FRACTION` of this
    machine's memory. ``what`` says what the bytes are; ``advice`` what to ask for instead."""
    total = machine_memory()
    if total is None or needed <= FRACTION * total:
        return
    size = "more than any machine holds" if not math.isfinite(needed) else f"{needed / 1e9:.3g} GB"
    raise error(
        f"{what} would take about {size}, over half of this machine's memory "
        f"({total / 1e9:.3g} GB): {advice}"
    )
