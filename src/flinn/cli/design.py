"""A controller's design options, ``--poles`` (continuous time, 1/s) and ``--lqr``, checked on
entry, and poles as the terminal shows them."""

from __future__ import annotations

import numpy as np

from ..errors import FlinnError

__all__ = ["lqr_weights", "poles_both", "poles_line", "show_poles", "stable_poles"]


def stable_poles(poles: list[float]) -> list[float]:
    """``--poles`` (continuous time, 1/s), refused unless every one is negative."""
    if not all(p < 0 for p in poles):
        shown = ", ".join(f"{p:g}" for p in poles)
        raise FlinnError(
            f"--poles are continuous-time poles in 1/s and must be negative, got {shown}"
        )
    return poles


def lqr_weights(weights: list[float], n: int, m: int) -> tuple:
    """``(Q, R)`` from ``--lqr``: n diagonal entries of Q, then one R (or m, one per input)."""
    if m > 1 and len(weights) == n + m:
        return np.diag(weights[:n]), np.asarray(weights[n:])
    if len(weights) != n + 1:
        extra = f" (or {n + m}, one R per input)" if m > 1 else ""
        raise FlinnError(
            f"--lqr needs {n} diagonal entries of Q and one R ({n + 1} numbers{extra}), "
            f"got {len(weights)}"
        )
    return np.diag(weights[:-1]), weights[-1]


def show_poles(poles: list, digits: int = 3) -> str:
    """``[[re, im], ...]`` as ``-3, -4, -1+2j``."""
    return ", ".join(
        f"{re:.{digits}g}" if abs(im) < 1e-9 else f"{re:.{digits}g}{im:+.{digits}g}j"
        for re, im in poles
    )


def poles_both(design: dict) -> str:
    """A design's poles both ways: continuous (1/s) and discrete (at the design's dt), in
    the same order, fastest first."""
    pairs = sorted(
        zip(design["poles_continuous"], design["poles"], strict=True), key=lambda p: p[0][0]
    )
    continuous = show_poles([c for c, _ in pairs])
    discrete = show_poles([d for _, d in pairs], digits=6)
    return f"{continuous} 1/s (discrete {discrete} at dt = {design['dt']:g} s)"


def poles_line(design: dict) -> str:
    """Designed poles, continuous (1/s) and discrete, and the continuous poles on the plant,
    of one design, for the terminal."""
    plant = design["poles_on_plant"]  # the poles, or why there are none (a sentence)
    on_plant = f"({plant})" if isinstance(plant, str) else show_poles(plant)
    return f"designed {poles_both(design)}; on the plant {on_plant}"
