"""Logs are cut where a periodic angle wraps, and nowhere else."""

from __future__ import annotations

import numpy as np

from flinn.plants import split_at_wraps


def test_a_wrap_cuts_and_a_fast_swing_does_not() -> None:
    theta = np.array([2.9, 3.1, -3.1, -2.9, -2.7, -2.5])  # wraps once, between 1 and 2
    x = np.c_[theta, np.full(6, 4.0)]
    u = np.arange(6.0)
    pieces = split_at_wraps(x, u, periodic=(0,), min_samples=2)
    assert [len(p[0]) for p in pieces] == [2, 4]
    np.testing.assert_array_equal(pieces[1][1], [2.0, 3.0, 4.0, 5.0])
    # The default keeps pieces of 3 samples or more; a non-periodic state never cuts.
    assert [len(p[0]) for p in split_at_wraps(x, u, periodic=(0,))] == [4]
    assert len(split_at_wraps(x, u, periodic=(1,))) == 1
    assert len(split_at_wraps(x, u, periodic=())) == 1
    steep = np.c_[np.linspace(-3.0, 3.0, 6), np.zeros(6)]  # steps of 1.2 rad: no wrap
    assert len(split_at_wraps(steep, u, periodic=(0,))) == 1
