"""Open-loop logs of a plant under given inputs: the first data set for a plant flinn
cannot simulate itself (a gymnasium environment, a user's model)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..data import Dataset
from ..errors import PlantError
from .spec import as_plant
from .wraps import split_at_wraps

__all__ = ["open_loop_data"]


def open_loop_data(plant: Any, x0: np.ndarray, u: np.ndarray) -> Dataset:
    """Run ``plant`` from ``x0`` ``(N, n)`` holding ``u[:, k]`` over period ``k``.

    Args:
        plant: any :class:`~flinn.plants.Plant` (or a built-in system, which needs a model
            period and is better simulated by :func:`flinn.generation.simulate_dataset`).
        x0: initial states ``(N, n)``.
        u: inputs ``(N, K+1)`` or ``(N, K+1, m)`` in input units, sample ``k`` held from
            ``k dt``; the last is never applied (the dataset convention). Inputs beyond the
            plant's input range are clipped by the plant, and the logs hold what was asked.

    Returns:
        A :class:`~flinn.data.Dataset` at the plant's ``dt``, trajectories that blew up (a
        NaN state) dropped, each cut where a ``periodic`` angle wraps (then ragged); its
        metadata names the plant.

    Raises:
        PlantError: shapes that do not match the plant, or every trajectory blew up.
    """
    checked = as_plant(plant)
    x0 = np.asarray(x0, dtype=np.float64)
    inputs = np.asarray(u, dtype=np.float64)
    if inputs.ndim == 2 and checked.m == 1:
        inputs = inputs[:, :, None]
    if inputs.ndim != 3 or inputs.shape[0] != len(x0) or inputs.shape[2] != checked.m:
        raise PlantError(
            f"u must be (N, K+1) or (N, K+1, {checked.m}) with N = {len(x0)}, got {inputs.shape}"
        )
    steps = inputs.shape[1] - 1
    xs = np.full((len(x0), steps + 1, checked.n), np.nan)
    xs[:, 0] = checked.reset(x0)
    for k in range(steps):
        xs[:, k + 1] = checked.step(inputs[:, k])
    keep = np.isfinite(xs).all(axis=(1, 2))
    if not keep.any():
        raise PlantError(f"plant {checked.name!r}: every open-loop trajectory blew up")
    logged = inputs[keep] if checked.m > 1 else inputs[keep, :, 0]
    pieces = [
        p
        for x, u in zip(xs[keep], logged, strict=True)
        for p in split_at_wraps(x, u, checked.periodic)
    ]
    if not pieces:
        raise PlantError(f"plant {checked.name!r}: no piece of 3 samples between angle wraps")
    known = checked.system
    return Dataset(
        [x for x, _ in pieces],
        [u for _, u in pieces],
        checked.dt,
        (getattr(known, "name", "") or None) if known is not None else None,
        checked.state_names,
        metadata={"generator": {"kind": "open loop on a plant", "plant": checked.name}},
    )
