"""Tests of InvertibleLinear and the learned discrete linear system (A, B)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg
import torch

from flinn.errors import ArgumentError
from flinn.models import DiscreteLinearModel, InvertibleLinear, brunovsky_zoh

torch.set_num_threads(1)


def chain(n: int) -> tuple[np.ndarray, np.ndarray]:
    a_c = np.diag(np.ones(n - 1), 1)
    b_c = np.zeros((n, 1))
    b_c[-1] = 1.0
    return a_c, b_c


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_invertible_linear_inverse_is_exact(n: int) -> None:
    torch.manual_seed(0)
    layer = InvertibleLinear(n).double()
    with torch.no_grad():
        for p in layer.parameters():
            p.normal_()
    z = torch.randn(30, n, dtype=torch.float64)
    assert torch.allclose(layer.inverse(layer(z)), z, rtol=0, atol=1e-12)
    with torch.no_grad():
        w = layer.weight
    assert torch.allclose(layer(z), z @ w.T + layer.bias, rtol=0, atol=1e-14)
    expected = float(layer.sign.prod()) * math.exp(float(layer.log_diag.detach().sum()))
    assert abs(float(torch.linalg.det(w)) / expected - 1.0) < 1e-12


@pytest.mark.parametrize("n", [2, 3, 4])
def test_invertible_linear_is_invertible_for_any_parameters(n: int) -> None:
    gen = torch.Generator().manual_seed(1)
    layer = InvertibleLinear(n).double()
    for trial in range(20):
        with torch.no_grad():
            layer.lower.copy_(50.0 * torch.randn(layer.lower.shape, generator=gen))
            layer.upper.copy_(50.0 * torch.randn(layer.upper.shape, generator=gen))
            layer.log_diag.copy_(8.0 * torch.randn(n, generator=gen))
            layer.bias.copy_(10.0 * torch.randn(n, generator=gen))
            if trial % 2:
                layer.sign.copy_(torch.where(torch.randn(n, generator=gen) > 0, 1.0, -1.0))
            w = layer.weight
            # det W = det P * prod(sign) * exp(sum log_diag): finite and never zero.
            det = float(layer.sign.prod()) * math.exp(float(layer.log_diag.sum()))
            assert det != 0.0 and math.isfinite(det)
            z_bar = torch.randn(10, n, generator=gen, dtype=torch.float64)
            z = layer.inverse(z_bar)
            # Triangular solves are backward stable: the residual is small relative to
            # |W| |z| whatever the conditioning of W.
            residual = (layer(z) - z_bar).abs().max()
            scale = float(w.abs().max() * z.abs().max() + z_bar.abs().max())
            assert float(residual) <= 1e-12 * scale


def test_brunovsky_initialisation_is_exact_zoh() -> None:
    for n, dt in [(1, 0.1), (2, 1e-3), (3, 5e-3), (4, 5e-3)]:
        a_c, b_c = chain(n)
        sys_d = control.c2d(control.ss(a_c, b_c, np.eye(n), np.zeros((n, 1))), dt, "zoh")
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n], aug[:n, n:] = a_c, b_c
        e = scipy.linalg.expm(aug * dt)
        model = DiscreteLinearModel(n, dt).double()
        a, b = (t.detach().numpy() for t in model.matrices())
        for ref_a, ref_b in [(sys_d.A, sys_d.B), (e[:n, :n], e[:n, n:]), brunovsky_zoh(n, dt)]:
            np.testing.assert_allclose(a, ref_a, rtol=1e-12, atol=1e-300)
            np.testing.assert_allclose(b, ref_b, rtol=1e-12, atol=1e-300)
        # The closed form: B_d[i] = dt^(n-i)/(n-i)!.
        closed = [dt ** (n - i) / math.factorial(n - i) for i in range(n)]
        np.testing.assert_allclose(b[:, 0], closed, rtol=1e-12)


def perturbed(n: int, dt: float, seed: int, dtype: torch.dtype) -> DiscreteLinearModel:
    model = DiscreteLinearModel(n, dt)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        model.delta_a.copy_(torch.randn(n, n, generator=gen))
        model.delta_b.copy_(0.3 * torch.randn(n, generator=gen))
    return model.to(dtype)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_controllability_matrix_matches_control_ctrb(n: int) -> None:
    model = perturbed(n, 0.01, 2, torch.float64)
    a, b = (t.detach().numpy() for t in model.matrices())
    gamma = model.controllability_matrix().detach().numpy()
    np.testing.assert_allclose(gamma, control.ctrb(a, b), rtol=1e-12, atol=1e-300)


def test_controllability_ratio_is_accurate_in_float32_for_c3() -> None:
    """C3 at 5 ms: det Gamma_0 = dt^10 ~ 1e-23, raw cond(Gamma) ~ 1e8; the ratio is fine."""
    n, dt = 4, 5e-3
    with torch.no_grad():
        r32 = float(DiscreteLinearModel(n, dt).controllability_ratio())
        r64 = float(DiscreteLinearModel(n, dt).double().controllability_ratio())
    assert abs(r32 - 1.0) < 1e-5
    assert abs(r64 - 1.0) < 1e-14
    for seed in range(3):
        r32 = float(perturbed(n, dt, seed, torch.float32).controllability_ratio().detach())
        m64 = perturbed(n, dt, seed, torch.float64)
        r64 = float(m64.controllability_ratio().detach())
        a, b = (t.detach().numpy() for t in m64.matrices())
        a0, b0 = brunovsky_zoh(n, dt)
        raw = abs(np.linalg.det(control.ctrb(a, b)) / np.linalg.det(control.ctrb(a0, b0)))
        assert abs(r64 / raw - 1.0) < 1e-8
        assert abs(r32 / r64 - 1.0) < 1e-4


def test_step_and_response_match_a_loop() -> None:
    n, m = 3, 37
    model = perturbed(n, 0.02, 3, torch.float64)
    z0 = torch.randn(5, n, dtype=torch.float64)
    v = torch.randn(5, m, dtype=torch.float64)
    a, b = model.matrices()
    z, out = z0, []
    for k in range(m):
        z = a @ z.T + b @ v[:, k][None]
        z = z.T
        out.append(z)
        assert torch.allclose(model.step(out[k - 1] if k else z0, v[:, k]), z, atol=1e-14)
    assert torch.allclose(model.response(z0, v), torch.stack(out, 1), rtol=1e-12, atol=1e-14)


def test_det_a_closed_form() -> None:
    model = perturbed(4, 0.05, 4, torch.float64)
    with torch.no_grad():
        assert abs(float(model.det_A() / torch.linalg.det(model.A)) - 1.0) < 1e-12


def test_state_space() -> None:
    model = perturbed(3, 0.005, 5, torch.float64)
    sys_d = model.to_state_space()
    assert isinstance(sys_d, control.StateSpace)
    assert sys_d.dt == 0.005
    a, b = (t.detach().numpy() for t in model.matrices())
    np.testing.assert_allclose(sys_d.A, a, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sys_d.B, b, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(sys_d.C, np.eye(3))
    np.testing.assert_array_equal(sys_d.D, np.zeros((3, 1)))


def test_parameters_move_continuous_rates() -> None:
    """A unit of delta_a[i, j] is a change of rate_scale (1/s) in A_c[i, j]."""
    model = DiscreteLinearModel(2, 1e-3, rate_scale=2.0).double()
    with torch.no_grad():
        model.delta_a[1, 0] = 1.5
        a_c, _ = model.continuous()
    assert float(a_c[1, 0]) == 3.0
    a_ref = scipy.linalg.expm(np.array([[0.0, 1.0], [3.0, 0.0]]) * 1e-3)
    np.testing.assert_allclose(model.A.detach().numpy(), a_ref, rtol=1e-12)


def test_invalid_arguments_raise_argument_error() -> None:
    with pytest.raises(ArgumentError, match="dt"):
        DiscreteLinearModel(2, 0.0)
    with pytest.raises(ArgumentError, match="n must"):
        DiscreteLinearModel(0, 1e-3)
    with pytest.raises(ArgumentError, match="rate_scale"):
        DiscreteLinearModel(2, 1e-3, rate_scale=0.0)
    with pytest.raises(ArgumentError, match="n must"):
        InvertibleLinear(0)
