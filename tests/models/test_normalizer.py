"""Tests of the fixed data normaliser."""

from __future__ import annotations

import pytest
import torch

from flinn.errors import ArgumentError, DataError
from flinn.models import Normalizer

torch.set_num_threads(1)


def test_fit_forward_inverse() -> None:
    gen = torch.Generator().manual_seed(0)
    scales = torch.tensor([0.5, 70.0, 3.0], dtype=torch.float64)
    data = 2.0 + scales * torch.randn(40, 25, 3, generator=gen, dtype=torch.float64)
    norm = Normalizer(3).double().fit(data)
    y = norm(data).reshape(-1, 3)
    assert torch.allclose(y.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(y.std(0, correction=0), torch.ones(3, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(norm.inverse(norm(data)), data, rtol=0, atol=1e-12)


def test_constant_column_is_only_shifted() -> None:
    data = torch.tensor([[1.0, 5.0], [3.0, 5.0]], dtype=torch.float64)
    norm = Normalizer(2).double().fit(data)
    assert norm.std.tolist() == [1.0, 1.0]
    assert norm.mean.tolist() == [2.0, 5.0]


def test_statistics_are_saved_buffers() -> None:
    norm = Normalizer(2).fit(torch.tensor([[0.0, 10.0], [2.0, 30.0]]))
    state = norm.state_dict()
    assert set(state) == {"mean", "std"}
    other = Normalizer(2)
    other.load_state_dict(state)
    assert torch.equal(other.mean, norm.mean) and torch.equal(other.std, norm.std)
    assert not list(norm.parameters())


def test_bad_size_is_an_argument_error() -> None:
    with pytest.raises(ArgumentError, match="size must be >= 1"):
        Normalizer(0)


def test_bad_data() -> None:
    with pytest.raises(DataError, match="shape"):
        Normalizer(2).fit(torch.zeros(4, 3))
    with pytest.raises(DataError, match="NaN"):
        Normalizer(1).fit(torch.tensor([[float("nan")]]))
