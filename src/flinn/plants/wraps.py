"""Logs of a plant with an angle that wraps: cut where the angle jumps by a turn.

An angle read as ``atan2(sin, cos)`` lives in ``(-pi, pi]``: a pendulum that swings over
the top jumps from ``pi`` to ``-pi`` in one sample. That jump is the chart, not the
dynamics, and a model fitted across it learns a jump that is not there. A plant names such
states in ``periodic`` (indices), and its logs are cut into pieces at every wrap.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["split_at_wraps"]


def split_at_wraps(
    x: np.ndarray, u: np.ndarray, periodic: Sequence[int], min_samples: int = 3
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pieces of one trajectory ``x`` ``(K+1, n)``, ``u`` ``(K+1, ...)`` with no step of
    more than ``pi`` in a ``periodic`` state (an angle with period ``2 pi``).

    The input at the last sample of a piece is the one held into the wrap: it is never used
    as a transition of that piece. Pieces shorter than ``min_samples`` are dropped.
    """
    if not periodic or len(x) < 2:
        return [(x, u)]
    step = np.abs(np.diff(x[:, list(periodic)], axis=0)).max(axis=1)
    cuts = np.flatnonzero(step > math.pi) + 1  # the first sample after each wrap
    pieces = []
    for start, end in zip(np.r_[0, cuts], np.r_[cuts, len(x)], strict=True):
        if end - start >= min_samples:
            pieces.append((x[start:end], u[start:end]))
    return pieces
