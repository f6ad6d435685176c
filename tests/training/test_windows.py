"""Window sampling: windows stay inside their trajectory, every start is reachable."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flinn.data import Dataset
from flinn.errors import DataError
from flinn.training import WindowSampler


def _ragged() -> Dataset:
    # Each sample encodes (trajectory, index) so a window's provenance can be read back.
    xs, us = [], []
    for i, length in enumerate([5, 9, 3]):
        k = np.arange(length, dtype=np.float64)
        xs.append(np.stack([np.full(length, float(i)), k], axis=1))
        us.append(100 * i + k)
    return Dataset(xs, us, dt=0.1)


def test_windows_are_contiguous_and_inside_one_trajectory() -> None:
    sampler = WindowSampler(_ragged(), dtype=torch.float64)
    x, u = sampler.sample(500, 3, np.random.default_rng(0))
    assert x.shape == (500, 4, 2) and u.shape == (500, 4)
    assert torch.all(x[:, :, 0] == x[:, :1, 0])  # one trajectory per window
    assert torch.all(torch.diff(x[:, :, 1], dim=1) == 1.0)  # consecutive samples
    assert torch.all(u == 100 * x[:, :, 0] + x[:, :, 1])
    # trajectory 2 has 3 samples: no window of 3 steps fits; 0 and 1 give 2 + 6 starts
    assert set(x[:, 0, 0].tolist()) == {0.0, 1.0}
    assert len(sampler.starts(3)) == 2 + 6
    starts = {(int(a), int(b)) for a, b in x[:, 0].tolist()}
    assert len(starts) == 8  # all reached in 500 draws


def test_no_window_fits() -> None:
    with pytest.raises(DataError, match="no trajectory has more than 9 samples"):
        WindowSampler(_ragged()).starts(9)


def test_sampling_is_seeded() -> None:
    sampler = WindowSampler(_ragged())
    a = sampler.sample(20, 2, np.random.default_rng(5))[0]
    b = sampler.sample(20, 2, np.random.default_rng(5))[0]
    assert torch.equal(a, b)
