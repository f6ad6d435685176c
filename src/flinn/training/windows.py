"""Training windows D_q: m+1 consecutive samples from random starts across all trajectories."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ..data import Dataset
from ..errors import DataError

__all__ = ["WindowSampler"]


class WindowSampler:
    """Draws batches of windows of ``window + 1`` samples from a (possibly ragged) dataset.

    All trajectories are stored end to end in one flat tensor; a window is a gather of
    consecutive rows from a start index that keeps it inside its trajectory, so every
    admissible (trajectory, start) pair is equally likely.

    Args:
        dataset: the trajectories.
        dtype, device: of the returned tensors.
    """

    def __init__(
        self,
        dataset: Dataset,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ) -> None:
        xs = [t.x for t in dataset]
        us = [t.u for t in dataset]
        self.lengths = np.array([len(u) for u in us], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        self.x = torch.as_tensor(np.concatenate(xs), dtype=dtype, device=device)
        self.u = torch.as_tensor(np.concatenate(us), dtype=dtype, device=device)
        self.device = torch.device(device)
        self._starts: dict[int, np.ndarray] = {}
        self._early: dict[int, np.ndarray] = {}

    def starts(self, window: int) -> np.ndarray:
        """Every admissible global start index for windows of ``window`` steps."""
        if window in self._starts:
            return self._starts[window]
        per_traj = [
            off + np.arange(length - window)
            for off, length in zip(self.offsets, self.lengths, strict=True)
            if length > window
        ]
        if not per_traj:
            raise DataError(
                f"no trajectory has more than {window} samples, so no window of {window} steps "
                f"fits (longest trajectory: {int(self.lengths.max())} samples)"
            )
        self._starts[window] = np.concatenate(per_traj)
        return self._starts[window]

    def early_starts(self, window: int) -> np.ndarray:
        """The admissible starts within the first ``window`` samples of each trajectory:
        windows that hold (part of) the transient from its initial state."""
        if window not in self._early:
            self.starts(window)  # raises the same DataError when no window fits
            self._early[window] = np.concatenate(
                [
                    off + np.arange(min(window, length - window))
                    for off, length in zip(self.offsets, self.lengths, strict=True)
                    if length > window
                ]
            )
        return self._early[window]

    def max_window(self) -> int:
        """Longest window (in steps) that fits in the longest trajectory."""
        return int(self.lengths.max()) - 1

    def sample(
        self,
        batch_size: int,
        window: int,
        generator: np.random.Generator,
        part: tuple[int, int] | None = None,
        early_fraction: float = 0.0,
    ) -> tuple[Tensor, Tensor]:
        """A batch: states (batch, window+1, n) and inputs (batch, window+1), or
        (batch, window+1, m) for a dataset with m >= 2 inputs.

        ``early_fraction``: the share of the batch's windows (rounded) drawn from
        :meth:`early_starts` instead of from every start; 0 draws exactly as before.

        ``part=(lo, hi)``: only windows ``lo .. hi - 1`` of the batch, drawn exactly as the
        whole batch is (the generator advances the same), so ranks that share a generator
        and take disjoint parts together hold the single-process batch.
        """
        starts = self.starts(window)
        chosen = starts[generator.integers(0, len(starts), size=batch_size)]
        early = round(early_fraction * batch_size)
        if early > 0:
            pool = self.early_starts(window)
            chosen[:early] = pool[generator.integers(0, len(pool), size=early)]
        if part is not None:
            chosen = chosen[part[0] : part[1]]
        return self.gather(chosen, window)

    def gather(self, starts: np.ndarray, window: int) -> tuple[Tensor, Tensor]:
        """Windows beginning at the given global start indices."""
        idx = torch.as_tensor(starts, device=self.device)[:, None] + torch.arange(
            window + 1, device=self.device
        )
        return self.x[idx], self.u[idx]
