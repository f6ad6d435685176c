"""InvertibleGain: beta = P L D U is invertible by construction, reduces to the paper's p(a)
for one input, and its solve/inverse agree with torch.linalg."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flinn.errors import ArgumentError, DataError
from flinn.models.input_gain import GainFactors, InvertibleGain, signed_floor

torch.set_num_threads(1)

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
F64 = torch.float64


def test_one_input_is_the_papers_floor_bit_for_bit() -> None:
    eps1 = 1e-3
    a = torch.tensor(
        [-2.5, -1e-3, -9.99e-4, -1e-9, -0.0, 0.0, 1e-9, 5e-4, 1e-3, 1.0000001e-3, 7.0], dtype=F64
    )
    gain = InvertibleGain(1, eps1=eps1)
    beta = gain(a[:, None])
    assert beta.shape == (len(a), 1, 1)
    assert torch.equal(beta[:, 0, 0], signed_floor(a, eps1))
    assert torch.equal(
        beta[:, 0, 0],
        torch.tensor(
            [-2.5, -1e-3, -1e-3, -1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1.0000001e-3, 7.0], dtype=F64
        ),
    )
    w = torch.linspace(-3, 3, len(a), dtype=F64)[:, None]
    assert torch.equal(gain.solve(a[:, None], w)[:, 0], w[:, 0] / signed_floor(a, eps1))
    a32 = a.float()
    assert torch.equal(gain(a32[:, None])[:, 0, 0], signed_floor(a32, eps1))


def test_layout_by_hand() -> None:
    # m = 3: raw = (d0, d1, d2, l10, l20, l21, u01, u02, u12)
    raw = torch.tensor([[2.0, -0.5, 3.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]], dtype=F64)
    factors = InvertibleGain(3).factors(raw)
    lower = torch.tensor([[1.0, 0, 0], [0.1, 1, 0], [0.2, 0.3, 1]], dtype=F64)
    upper = torch.tensor([[1.0, 0.4, 0.5], [0, 1, 0.6], [0, 0, 1]], dtype=F64)
    assert torch.equal(factors.lower[0], lower) and torch.equal(factors.upper[0], upper)
    assert torch.equal(factors.diagonal[0], torch.tensor([2.0, -0.5, 3.0], dtype=F64))
    expected = lower @ torch.diag(torch.tensor([2.0, -0.5, 3.0], dtype=F64)) @ upper
    assert torch.allclose(factors.matrix()[0], expected, rtol=1e-15, atol=0)
    assert factors.det().item() == pytest.approx(-3.0, rel=1e-15)
    # m = 2 written out: [[d0, d0 u], [l d0, l d0 u + d1]]
    d0, d1, lo, up = 1.5, -0.7, 0.3, -2.0
    beta = InvertibleGain(2)(torch.tensor([d0, d1, lo, up], dtype=F64))
    by_hand = torch.tensor([[d0, d0 * up], [lo * d0, lo * d0 * up + d1]], dtype=F64)
    assert torch.allclose(beta, by_hand, rtol=1e-15, atol=1e-15)


@st.composite
def cases(draw: st.DrawFn) -> tuple[int, float, torch.Tensor, torch.Tensor]:
    m = draw(st.integers(1, 4))
    eps1 = draw(st.sampled_from([1e-3, 0.1, 1.0]))
    batch = draw(st.integers(1, 3))
    values = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
    raw = draw(st.lists(values, min_size=batch * m * m, max_size=batch * m * m))
    w = draw(st.lists(values, min_size=batch * m, max_size=batch * m))
    return (
        m,
        eps1,
        torch.tensor(raw, dtype=F64).reshape(batch, m * m),
        torch.tensor(w, dtype=F64).reshape(batch, m),
    )


@SETTINGS
@given(cases())
def test_invertible_and_solve_agrees_with_linalg(case: tuple) -> None:
    m, eps1, raw, w = case
    gain = InvertibleGain(m, eps1=eps1)
    factors = gain.factors(raw)
    beta = factors.matrix()
    det = factors.det()
    assert bool((det.abs() >= eps1**m * (1 - 1e-15)).all())
    assert torch.allclose(torch.linalg.det(beta), det, rtol=1e-8, atol=0)
    cond = torch.linalg.cond(beta)
    assert bool(torch.isfinite(cond).all())
    x = gain.solve(raw, w)
    ref = torch.linalg.solve(beta, w)
    scale = ref.norm(dim=-1) + w.norm(dim=-1) / torch.linalg.matrix_norm(beta, ord=2)
    assert bool(((x - ref).norm(dim=-1) <= 1e-13 * cond * scale + 1e-300).all())
    inv = gain.inverse(raw)
    eye = torch.eye(m, dtype=F64).expand_as(beta)
    residual = torch.linalg.matrix_norm(inv @ beta - eye, ord=2)
    assert bool((residual <= 1e-13 * cond).all())
    assert torch.allclose(factors.apply(x), w, rtol=0, atol=1e-12 * float(cond.max()) * 3)


@SETTINGS
@given(cases())
def test_gradients_are_finite(case: tuple) -> None:
    m, eps1, raw, w = case
    raw = raw.clone().requires_grad_(True)
    w = w.clone().requires_grad_(True)
    gain = InvertibleGain(m, eps1=eps1)
    loss = gain.solve(raw, w).sum() + gain(raw).sum() + gain.inverse(raw).sum()
    loss.backward()
    assert bool(torch.isfinite(raw.grad).all()) and bool(torch.isfinite(w.grad).all())


def test_gradients_reach_every_entry_and_match_finite_differences() -> None:
    gen = torch.Generator().manual_seed(0)
    m = 3
    raw = torch.randn(4, m * m, generator=gen, dtype=F64)
    raw[:, :m] = raw[:, :m].sign() * (0.5 + raw[:, :m].abs())  # off the floor's kink
    w = torch.randn(4, m, generator=gen, dtype=F64)
    gain = InvertibleGain(m, eps1=1e-3, permutation=[2, 0, 1])
    weights = torch.randn(4, m, m, generator=gen, dtype=F64)
    r = raw.clone().requires_grad_(True)
    ((gain(r) * weights).sum() + gain.solve(r, w).sum()).backward()
    assert bool((r.grad != 0).all())
    assert torch.autograd.gradcheck(lambda q: gain.solve(q, w), (raw.clone().requires_grad_(),))
    assert torch.autograd.gradcheck(lambda q: gain.inverse(q), (raw.clone().requires_grad_(),))
    # a floored diagonal entry is constant in its raw value: no gradient there (as p(a))
    raw2 = raw.clone()
    raw2[:, 1] = 1e-4
    r2 = raw2.requires_grad_(True)
    gain(r2).sum().backward()
    assert bool((r2.grad[:, 1] == 0).all())


def test_a_permutation_reaches_the_swap() -> None:
    gain = InvertibleGain(2, permutation=[1, 0])
    raw = torch.tensor([[1.0, 1.0, 0.0, 0.0]], dtype=F64)
    swap = torch.tensor([[0.0, 1.0], [1.0, 0.0]], dtype=F64)
    assert torch.equal(gain(raw)[0], swap)  # no L D U without P reaches it
    assert gain.factors(raw).det().item() == -1.0
    w = torch.tensor([[3.0, -4.0]], dtype=F64)
    assert torch.equal(gain.solve(raw, w), torch.tensor([[-4.0, 3.0]], dtype=F64))
    gen = torch.Generator().manual_seed(1)
    raw3 = torch.randn(5, 9, generator=gen, dtype=F64)
    g3 = InvertibleGain(3, permutation=(1, 2, 0))
    beta = g3(raw3)
    assert torch.allclose(beta, InvertibleGain(3)(raw3)[:, [1, 2, 0]], rtol=0, atol=0)
    assert torch.allclose(torch.linalg.det(beta), g3.factors(raw3).det(), rtol=1e-10)
    assert torch.allclose(g3.inverse(raw3), torch.linalg.inv(beta), rtol=1e-9, atol=1e-9)
    assert InvertibleGain(3, permutation=[0, 1, 2]).permutation is None


def test_batch_shapes_and_dtypes() -> None:
    gain = InvertibleGain(2)
    raw = torch.randn(2, 3, 4, generator=torch.Generator().manual_seed(2))
    assert gain(raw).shape == (2, 3, 2, 2) and gain(raw).dtype == torch.float32
    assert gain.solve(raw, torch.ones(2, 3, 2)).shape == (2, 3, 2)
    assert gain.solve(raw, torch.ones(2)).shape == (2, 3, 2)  # w broadcasts
    assert gain.inverse(raw).shape == (2, 3, 2, 2)
    assert gain(torch.zeros(4)).shape == (2, 2)
    assert isinstance(gain.factors(raw), GainFactors) and gain.factors(raw).m == 2
    assert gain.raw_size == 4 and list(gain.parameters()) == [] and gain.state_dict() == {}
    assert "m=2" in repr(gain)


def test_mistakes() -> None:
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ArgumentError):
            InvertibleGain(bad)  # type: ignore[arg-type]
    for eps in (0.0, -1e-3, math.nan, math.inf):
        with pytest.raises(ArgumentError):
            InvertibleGain(2, eps1=eps)
    with pytest.raises(ArgumentError, match="permutation"):
        InvertibleGain(2, permutation=[0, 0])
    with pytest.raises(DataError, match="raw must have shape"):
        InvertibleGain(2)(torch.zeros(3, 3))
    with pytest.raises(DataError, match="w must have shape"):
        InvertibleGain(2).solve(torch.zeros(3, 4), torch.zeros(3, 3))
