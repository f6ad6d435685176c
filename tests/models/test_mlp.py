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


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_blocks_of_rows_change_nothing(dtype: torch.dtype, monkeypatch) -> None:
    import flinn.models.mlp as mlp_module

    torch.manual_seed(0)
    net = MLP(3, 2, hidden=(16, 16)).to(dtype)
    x = torch.randn(7, 150, 3, dtype=dtype, requires_grad=True)  # 1,050 rows
    outputs, grads = [], []
    for rows in (10**9, 64, 100):  # one pass; blocks of 64; blocks of 100 (a short last one)
        monkeypatch.setattr(mlp_module, "CHUNK_ROWS", rows)
        out = net(x)
        assert out.shape == (7, 150, 2)
        weights = torch.arange(out.numel(), dtype=dtype).reshape(out.shape).sin()
        grads.append(torch.autograd.grad((out * weights).sum(), [x, *net.parameters()]))
        outputs.append(out.detach())
    for out, grad in zip(outputs[1:], grads[1:], strict=True):
        assert torch.equal(out, outputs[0])  # rows are independent: bit for bit
        for g, g0 in zip(grad, grads[0], strict=True):
            # weight gradients sum over rows in another order
            tol = 1e-5 if dtype == torch.float32 else 1e-12
            torch.testing.assert_close(g, g0, rtol=tol, atol=tol * float(g0.abs().max()))
