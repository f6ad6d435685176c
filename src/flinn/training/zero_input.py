"""Zero-input trajectories for stage 1 of the two-stage strategy (the paper's Remark 3)."""

from __future__ import annotations

from ..data import Dataset
from ..generation import simulate_dataset
from ..systems import ControlAffineSystem

__all__ = ["simulate_zero_input"]


def simulate_zero_input(
    system: ControlAffineSystem, like: Dataset, seed: int, progress: bool = False
) -> Dataset:
    """Simulate ``system`` with ``u = 0`` into trajectories shaped like the dataset ``like``:
    as many, as long as its shortest one, at its sampling rate.

    Stage 1 learns ``gamma``, ``phi``, ``A`` and ``B`` from these, where ``beta`` plays no
    part. Give a ``seed`` other than the training data's, so that the initial states differ.
    """
    return simulate_dataset(
        system,
        trajectories=like.num_trajectories,
        duration=(int(like.lengths.min()) - 1) * like.dt,
        rate=like.rate,
        seed=seed,
        zero_input=True,
        progress=progress,
    )
