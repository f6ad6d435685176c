"""Tests of the coordinate coupling blocks and the invertible map phi."""

from __future__ import annotations

import pytest
import torch

from flinn.errors import ArgumentError
from flinn.models import CoordinateCoupling, InvertibleMap

torch.set_num_threads(1)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_coupling_inverse_is_exact(n: int) -> None:
    torch.manual_seed(0)
    block = CoordinateCoupling(n, hidden=(16,)).double()
    x = 3.0 * torch.randn(50, n, dtype=torch.float64)
    z = block(x)
    assert torch.allclose(block.inverse(z), x, rtol=0, atol=1e-12)
    assert torch.allclose(block(block.inverse(x)), x, rtol=0, atol=1e-12)


def test_coupling_follows_the_papers_equations() -> None:
    """z1 = x1 e^{s1(x2, x3)} + t1(x2, x3); z2 uses (z1, x3); z3 uses (z1, z2)."""
    torch.manual_seed(1)
    block = CoordinateCoupling(3, hidden=(8,), s_bound=0.7).double()
    x = torch.randn(6, 3, dtype=torch.float64)

    def st(i: int, others: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raw = block.nets[i](others)
        return 0.7 * torch.tanh(raw[:, 0] / 0.7), raw[:, 1]

    s, t = st(0, torch.stack([x[:, 1], x[:, 2]], 1))
    z1 = x[:, 0] * torch.exp(s) + t
    s, t = st(1, torch.stack([z1, x[:, 2]], 1))
    z2 = x[:, 1] * torch.exp(s) + t
    s, t = st(2, torch.stack([z1, z2], 1))
    z3 = x[:, 2] * torch.exp(s) + t
    assert torch.allclose(block(x), torch.stack([z1, z2, z3], 1), rtol=0, atol=1e-14)


def test_scale_is_bounded() -> None:
    torch.manual_seed(2)
    block = CoordinateCoupling(2, hidden=(8,), s_bound=0.5).double()
    with torch.no_grad():
        for p in block.parameters():
            p.mul_(100.0)  # drive the raw scale far into saturation
    x = torch.randn(200, 2, dtype=torch.float64)
    # Per-coordinate |s_i| < s_bound, so |log det| < n * s_bound.
    assert block.log_abs_det_jacobian(x).abs().max() <= 2 * 0.5 + 1e-12


def test_one_dimensional_coupling_uses_learned_constants() -> None:
    block = CoordinateCoupling(1).double()
    with torch.no_grad():
        block.constants.copy_(torch.tensor([0.3, -2.0], dtype=torch.float64))
    x = torch.linspace(-1, 1, 5, dtype=torch.float64)[:, None]
    expected = x * torch.exp(torch.tanh(torch.tensor(0.3, dtype=torch.float64))) - 2.0
    assert torch.allclose(block(x), expected, rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", [1, 2, 4])
@pytest.mark.parametrize("blocks", [1, 3])
def test_log_det_matches_autograd_jacobian(n: int, blocks: int) -> None:
    torch.manual_seed(3)
    phi = InvertibleMap(n, blocks=blocks, hidden=(8,)).double()
    with torch.no_grad():
        phi.linear.log_diag.normal_()
        phi.linear.lower.normal_()
    x = torch.randn(n, dtype=torch.float64)
    jac = torch.autograd.functional.jacobian(phi, x)
    expected = torch.linalg.slogdet(jac).logabsdet
    with torch.no_grad():
        got = phi.log_abs_det_jacobian(x[None])[0]
    assert abs(float(got - expected)) < 1e-10


def test_batched_leading_dimensions() -> None:
    torch.manual_seed(4)
    phi = InvertibleMap(3, blocks=2, hidden=(8,)).double()
    x = torch.randn(4, 5, 3, dtype=torch.float64)
    z = phi(x)
    assert z.shape == (4, 5, 3)
    assert torch.allclose(z.reshape(-1, 3), phi(x.reshape(-1, 3)), rtol=0, atol=1e-14)
    assert torch.allclose(phi.inverse(z), x, rtol=0, atol=1e-12)


def test_invalid_arguments_raise_argument_error() -> None:
    with pytest.raises(ArgumentError, match="s_bound"):
        CoordinateCoupling(2, s_bound=0.0)
    with pytest.raises(ArgumentError, match="n must be >= 1"):
        CoordinateCoupling(0)
    with pytest.raises(ArgumentError, match="blocks"):
        InvertibleMap(2, blocks=0)
    with pytest.raises(ValueError, match="blocks"):  # still a ValueError for old callers
        InvertibleMap(2, blocks=0)
