"""Tests of the MLP building block: shapes and argument errors."""

from __future__ import annotations

import pytest
import torch

from flinn.errors import ArgumentError
from flinn.models import MLP


def test_shapes() -> None:
    assert MLP(3, 2, hidden=(8, 8))(torch.zeros(5, 4, 3)).shape == (5, 4, 2)
    assert MLP(3, 2, hidden=())(torch.zeros(5, 3)).shape == (5, 2)


@pytest.mark.parametrize(
    ("args", "message"),
    [((0, 2, (8,)), "MLP widths"), ((3, 0, (8,)), "MLP widths"), ((3, 2, (8, 0)), "hidden")],
)
def test_bad_widths_raise_argument_error(args: tuple, message: str) -> None:
    with pytest.raises(ArgumentError, match=message):
        MLP(*args)
