"""The dither of identification for control: a seeded sum of sines per loop and input.

``flinn collect`` adds it to the model's own controller on a simulated plant, and
``flinn export --dither-rms`` writes the same schedule to a CSV for a plant flinn cannot
run (hardware): both come from :func:`dither_schedule`, so one seed gives one signal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_write_text
from .errors import ArgumentError

__all__ = ["DITHER_BAND_HZ", "dither_schedule", "write_dither_csv"]

#: The dither's frequency band, Hz: 8 sines with frequencies drawn uniformly in it.
DITHER_BAND_HZ = (0.2, 5.0)
_SINES = 8


def dither_schedule(
    seed: int,
    count: int,
    times: np.ndarray,
    rms: float | Sequence[float],
    m: int = 1,
    band: tuple[float, float] = DITHER_BAND_HZ,
) -> np.ndarray:
    """``(count, K+1, m)`` dither values (input units) at ``times`` ``(K+1,)`` (s).

    One sum of 8 sines per loop and input, frequencies uniform in ``band`` (Hz), random
    phases, total rms ``rms`` (a number, or ``m`` numbers, one per input). The generator
    ``numpy.random.default_rng(seed)`` draws the single-input sines first and, for
    ``m >= 2``, the per-input ones after them (the order the logs of earlier runs used).
    """
    rms_m = np.broadcast_to(np.asarray(rms, dtype=np.float64), (m,))
    if not (np.isfinite(rms_m).all() and (rms_m > 0).all()):
        raise ArgumentError(f"dither rms must be positive (one number or {m}), got {rms!r}")
    t = np.asarray(times, dtype=np.float64)
    rng = np.random.default_rng(seed)
    freqs = rng.uniform(band[0], band[1], size=(count, _SINES))
    phases = rng.uniform(0.0, 2 * np.pi, size=(count, _SINES))
    if m == 1:
        waves = np.sin(2 * np.pi * freqs[:, None, :] * t[None, :, None] + phases[:, None, :])
        return (waves.sum(axis=-1) * (rms_m[0] * math.sqrt(2.0 / _SINES)))[:, :, None]
    freqs = rng.uniform(band[0], band[1], size=(count, m, _SINES))
    phases = rng.uniform(0.0, 2 * np.pi, size=(count, m, _SINES))
    waves = np.sin(
        2 * np.pi * freqs[:, None, :, :] * t[None, :, None, None] + phases[:, None, :, :]
    )
    return waves.sum(axis=-1) * (rms_m * math.sqrt(2.0 / _SINES))


def write_dither_csv(
    path: str | Path, dt: float, duration: float, rms: Any, m: int, seed: int, runs: int = 1
) -> Path:
    """Write ``run,k,t,d`` (``d1..dm`` for ``m >= 2``) rows: the dither of ``runs`` loops of
    ``duration`` s sampled every ``dt`` s, to add to the controller's ``u`` at sample ``k``
    (then clip to its input bounds). Refuses to overwrite a file."""
    from .simulate import sampling_periods

    steps = sampling_periods(duration, dt)
    times = np.arange(steps + 1) * dt
    values = dither_schedule(seed, runs, times, rms, m)
    where = Path(path)
    if where.exists():
        raise ArgumentError(
            f"{where} exists: flinn does not overwrite it; remove it or pick another"
        )
    names = ["d"] if m == 1 else [f"d{j + 1}" for j in range(m)]
    lines = [",".join(["run", "k", "t", *names])]
    for r in range(runs):
        for k, tk in enumerate(times):
            row = [str(r), str(k), repr(float(tk))] + [repr(float(v)) for v in values[r, k]]
            lines.append(",".join(row))
    return atomic_write_text(where, "\n".join(lines) + "\n")
