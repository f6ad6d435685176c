"""First logs of a plant: open-loop runs under the paper's multi-sine (``flinn simulate --plant``).

A user whose plant flinn can step (a gymnasium environment, a Python model) needs logs
before any model exists. :func:`multisine_data` makes them the way flinn simulates its
built-in systems: seeded starts in the plant's state box, and the paper's filtered
multi-sine (:class:`~flinn.signals.MultiSine`, one per input) scaled to the input range.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..data import Dataset
from ..errors import PlantError
from ..memory_budget import require_fits, trajectory_bytes
from ..signals import MultiSine
from .rollout import open_loop_data
from .spec import as_plant

__all__ = ["multisine_data"]


def multisine_data(
    plant: Any,
    trajectories: int,
    duration: float,
    seed: int = 0,
    start_fraction: float = 0.5,
    amplitude: float | None = None,
) -> Dataset:
    """Open-loop logs of ``plant``: ``trajectories`` runs of ``duration`` seconds.

    Each run starts at a state drawn uniformly from the middle ``start_fraction`` of the
    plant's ``state_box`` (a state whose box is unbounded starts at 0, or at its finite
    bound), and holds, over each period, ``u = c + a s(t)`` clipped to the input range:
    ``s`` the paper's multi-sine (three sines, amplitudes ~ N(1, 1), 0.5-1.5 rad/s,
    re-drawn every 0.25 s; independent per input), ``c`` the middle of the range and ``a``
    ``amplitude`` (input units) or, by default, half the range's half-width.

    Args:
        plant: any :class:`~flinn.plants.Plant` (a checked one, a loop, a batch).
        trajectories: number of runs, >= 1.
        duration: seconds per run, at least one period.
        seed: seeds the starts and the excitation.
        start_fraction: the share of the box's width the starts are drawn from, (0, 1].
        amplitude: the excitation's scale, input units (> 0); needed where the input range
            is unbounded.

    Returns:
        The logs at the plant's ``dt`` (:func:`~flinn.plants.open_loop_data`: runs that blew
        up dropped, angle wraps cut), their metadata naming the plant and these settings.

    Raises:
        PlantError: bad settings, an unbounded input range without ``amplitude``, or logs
            that would not fit in half this machine's memory (one line).
    """
    checked = as_plant(plant)
    if trajectories < 1:
        raise PlantError(f"trajectories must be >= 1, got {trajectories}")
    if not 0.0 < start_fraction <= 1.0:
        raise PlantError(f"start_fraction must be in (0, 1], got {start_fraction}")
    steps = round(duration / checked.dt) if np.isfinite(duration) else 0
    if steps < 1:
        raise PlantError(f"duration must be at least one period ({checked.dt:g} s), got {duration}")
    require_fits(
        trajectory_bytes(trajectories, duration, checked.dt, checked.n + checked.m + 1),
        f"{trajectories} runs of {duration:g} s every {checked.dt:g} s",
        "log fewer or shorter runs",
        PlantError,
    )
    rng = np.random.default_rng(seed)
    x0 = _starts(checked.state_box, start_fraction, trajectories, rng)
    center, scale = _input_scale(checked, amplitude)
    times = np.arange(steps + 1) * checked.dt
    signal = MultiSine.sample(trajectories * checked.m, float(times[-1]), seed=seed)
    s = signal.sample_at(times).numpy().reshape(trajectories, checked.m, -1).transpose(0, 2, 1)
    u = np.clip(center + scale * s, *checked.input_range)
    data = open_loop_data(checked, x0, u if checked.m > 1 else u[:, :, 0])
    settings = {"seed": seed, "start_fraction": start_fraction, "amplitude": scale.tolist()}
    kind = {"kind": "multi-sine on a plant", "plant": checked.name, **settings}
    return data.with_metadata({"generator": kind})


def _starts(
    box: tuple[np.ndarray, np.ndarray], fraction: float, count: int, rng: np.random.Generator
) -> np.ndarray:
    """``count`` states uniform in the middle ``fraction`` of ``box`` ``(count, n)``."""
    mid, half = _middle(*box)
    return mid + half * fraction * rng.uniform(-1.0, 1.0, size=(count, len(mid)))


def _middle(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The middle of each ``[low, high]`` and its half-width; 0 (or the finite bound) and
    0 where a side is unbounded."""
    bounded = np.isfinite(low) & np.isfinite(high)
    mid = np.clip(0.0, low, high)
    mid[bounded] = (low[bounded] + high[bounded]) / 2
    half = np.zeros_like(mid)
    half[bounded] = (high[bounded] - low[bounded]) / 2
    return mid, half


def _input_scale(plant: Any, amplitude: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The excitation's center and scale per input, each ``(m,)``."""
    center, half = _middle(*plant.input_range)
    if amplitude is not None:
        if not (np.isfinite(amplitude) and amplitude > 0):
            raise PlantError(f"amplitude must be a positive number, got {amplitude}")
        return center, np.full(len(center), float(amplitude))
    if not np.isfinite(np.concatenate(plant.input_range)).all():
        raise PlantError(
            f"plant {plant.name!r} has an unbounded input range: give the excitation's "
            "amplitude (--amplitude, input units)"
        )
    return center, half / 2
