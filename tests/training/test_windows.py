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


def test_early_windows_begin_within_one_window_of_a_start() -> None:
    sampler = WindowSampler(_ragged(), dtype=torch.float64)
    x, _ = sampler.sample(400, 2, np.random.default_rng(1), early_fraction=0.25)
    first = x[:, 0, 1]
    assert torch.all(first[:100] < 2)  # the early share: start index 0 or 1
    assert torch.any(first[100:] >= 2)  # the rest: every start, as before
    # starts 0-2 (5 samples), 0-6 (9) and 0 (3): the early ones 0, 1 / 0, 1 / 0
    assert len(sampler.early_starts(2)) == 5


def test_no_early_windows_draws_as_before() -> None:
    sampler = WindowSampler(_ragged())
    a = sampler.sample(20, 2, np.random.default_rng(5))[0]
    b = sampler.sample(20, 2, np.random.default_rng(5), early_fraction=0.0)[0]
    assert torch.equal(a, b)


def test_early_windows_keep_the_shards_of_one_batch() -> None:
    sampler = WindowSampler(_ragged())
    whole = sampler.sample(8, 2, np.random.default_rng(3), early_fraction=0.5)[0]
    parts = [
        sampler.sample(8, 2, np.random.default_rng(3), (lo, lo + 4), early_fraction=0.5)[0]
        for lo in (0, 4)
    ]
    assert torch.equal(torch.cat(parts), whole)
