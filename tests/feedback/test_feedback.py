"""Pole placement and the linearising controller, against closed-form closed loops."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
import torch

from flinn import FLNet  # the model flinn hands out: the network with .controller
from flinn.errors import FlinnError
from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.feedback import LinearizingController, place_gain, poles_from_continuous
from flinn.models import ModelConfig, brunovsky_zoh
from flinn.systems import FunctionSystem

torch.set_num_threads(1)


def linear_flnet(
    dt: float,
    pair: tuple[np.ndarray, np.ndarray] | None = None,
    alpha_gain: tuple[float, float] = (0.0, 0.0),
    beta: float = 1.0,
    hidden: tuple[int, ...] = (8,),
) -> FLNet:
    """A float64 n = 2 FLNet set by hand: ``phi(x) = x``, ``alpha(x) = alpha_gain . x``,
    ``beta(x) = beta`` and the discrete ``pair`` ``(A, B)`` (default: the chain's ZOH)."""
    model = FLNet(
        2,
        dt,
        ModelConfig(
            dtype="float64", alpha_hidden=(), beta_hidden=(), coupling_hidden=hidden, blocks=1
        ),
    )
    with torch.no_grad():
        # Coupling s_i = t_i = 0: each block is the identity; the final W z + b starts at I, 0.
        for net in model.inn.blocks[0].nets:
            net.net[-1].weight.zero_()
            net.net[-1].bias.zero_()
        # Normalisers keep their unfitted mean 0 / std 1, so alpha = a(x), beta = p(b(x)).
        model.alpha_net.net[-1].weight.copy_(torch.tensor([alpha_gain], dtype=torch.float64))
        model.alpha_net.net[-1].bias.zero_()
        model.beta_net.net[-1].weight.zero_()
        model.beta_net.net[-1].bias.fill_(beta)
        if pair is not None:
            # Invert the ZOH parametrisation A = e^X, B = dt phi1(X) B_c with X = A_c dt.
            a, b = pair
            x = scipy.linalg.logm(a).real
            aug = np.zeros((4, 4))
            aug[:2, :2], aug[:2, 2:] = x, np.eye(2)
            phi1 = scipy.linalg.expm(aug)[:2, 2:]
            b_c = np.linalg.solve(dt * phi1, b[:, 0])
            # A_c = shift + rate_scale * delta_a, B_c = e_2 + rate_scale * delta_b.
            scale = model.linear.rate_scale
            model.linear.delta_a.copy_(torch.as_tensor((x / dt - np.diag([1.0], 1)) / scale))
            model.linear.delta_b.copy_(torch.as_tensor((b_c - np.array([0.0, 1.0])) / scale))
    return model


def zoh(a_c: np.ndarray, b_c: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``x' = a_c x + b_c u``."""
    n = a_c.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n:] = a_c, b_c
    e = scipy.linalg.expm(aug * dt)
    return e[:n, :n], e[:n, n:]


def chain_system(drift: tuple[float, float] = (0.0, 0.0), gain: float = 1.0) -> FunctionSystem:
    """``x1' = x2``, ``x2' = drift . x + gain u``."""

    def f(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([x[:, 1], drift[0] * x[:, 0] + drift[1] * x[:, 1]], dim=1)

    def g(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.zeros_like(x[:, 0]), torch.full_like(x[:, 0], gain)], dim=1)

    return FunctionSystem(f, g, dim=2, name="chain")


def matched(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance between two pole sets, each pole paired with its nearest."""
    a, b = np.sort_complex(np.asarray(a, complex)), np.sort_complex(np.asarray(b, complex))
    return float(np.abs(a - b).max())


# -- place_gain ----------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_place_gain_random_pairs(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    b = rng.normal(size=(n, 1))
    poles = rng.uniform(-0.9, 0.9, n)
    if n >= 2:  # one conjugate pair, inside the unit circle
        r, w = rng.uniform(0.3, 0.9), rng.uniform(0.2, 2.0)
        poles[:2] = [r * np.cos(w), r * np.cos(w)]
        poles = poles.astype(complex)
        poles[0] += 1j * r * np.sin(w)
        poles[1] -= 1j * r * np.sin(w)
    k = place_gain((a, b), poles)
    assert k.shape == (1, n) and k.dtype == np.float64
    assert matched(np.linalg.eigvals(a + b @ k), poles) < 1e-8


@pytest.mark.parametrize(("n", "dt"), [(2, 1e-3), (3, 5e-3), (4, 5e-3)])
def test_place_gain_brunovsky_zoh(n: int, dt: float) -> None:
    a, b = brunovsky_zoh(n, dt)
    poles = poles_from_continuous([-3.0, -5.0, -8.0, -13.0][:n], dt)
    k = place_gain((a, b), poles)
    assert matched(np.linalg.eigvals(a + b @ k), poles) < 1e-8
    # flinn's sign is the opposite of python-control's (A - B K).
    assert np.allclose(k, -control.place(a, b, poles), rtol=1e-10, atol=0)


def test_place_gain_repeated_poles_use_ackermann() -> None:
    a, b = brunovsky_zoh(2, 0.01)
    k = place_gain((a, b), [0.95, 0.95])
    # A double pole is a Jordan block: its eigenvalues move by sqrt(rounding) ~ 1e-8, so
    # compare the characteristic polynomial (well conditioned) instead.
    assert np.allclose(np.poly(a + b @ k), np.poly([0.95, 0.95]), rtol=0, atol=1e-12)


def test_place_gain_accepts_model_and_state_space() -> None:
    model = linear_flnet(1e-3)
    poles = [0.99, 0.98]
    k_model = place_gain(model, poles)
    k_ss = place_gain(model.state_space(), poles)
    a, b = brunovsky_zoh(2, 1e-3)
    assert np.allclose(k_model, place_gain((a, b), poles), rtol=1e-9, atol=0)
    assert np.allclose(k_model, k_ss, rtol=1e-12, atol=0)


def test_place_gain_errors() -> None:
    a, b = brunovsky_zoh(2, 0.01)
    with pytest.raises(FlinnError, match="2 values"):
        place_gain((a, b), [0.5])
    with pytest.raises(FlinnError, match="unit circle"):
        place_gain((a, b), [0.5, 1.2])
    with pytest.raises(FlinnError, match="unit circle"):
        place_gain((a, b), [0.5, 1.0])
    with pytest.raises(FlinnError, match="conjugate"):
        place_gain((a, b), [0.5 + 0.1j, 0.5 + 0.1j])
    with pytest.raises(FlinnError, match="finite"):
        place_gain((a, b), [0.5, np.nan])
    with pytest.raises(FlinnError, match="shape"):
        place_gain((a, np.ones((3, 1))), [0.5, 0.6])
    with pytest.raises(FlinnError, match="discrete"):
        place_gain(control.ss(a, b, np.eye(2), 0), [0.5, 0.6])
    with pytest.raises(FlinnError, match="controllable"):
        place_gain((np.diag([0.5, 0.6]), np.array([[1.0], [0.0]])), [0.1, 0.2])
    with pytest.warns(UserWarning, match="unit circle"):
        k = place_gain((a, b), [0.5, 1.1], allow_unstable=True)
    assert matched(np.linalg.eigvals(a + b @ k), [0.5, 1.1]) < 1e-8


def test_poles_from_continuous() -> None:
    z = poles_from_continuous([-2.0, -5.0], 0.1)
    assert z.dtype == np.float64
    assert np.allclose(z, np.exp([-0.2, -0.5]), rtol=1e-15, atol=0)
    zc = poles_from_continuous([-1 + 2j, -1 - 2j], 0.05)
    assert np.allclose(zc, np.exp(np.array([-1 + 2j, -1 - 2j]) * 0.05), rtol=1e-15, atol=0)
    with pytest.raises(FlinnError, match="dt"):
        poles_from_continuous([-1.0], 0.0)


# -- the controller ------------------------------------------------------------------------


def test_hand_built_model_is_the_exact_chain_linearisation() -> None:
    model = linear_flnet(0.01)
    x = torch.randn(7, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert torch.equal(model.phi(x), x)
    assert torch.equal(model.phi_inverse(x), x)
    assert torch.equal(model.alpha(x), torch.zeros(7, dtype=torch.float64))
    assert torch.equal(model.beta(x), torch.ones(7, dtype=torch.float64))
    a, b = brunovsky_zoh(2, 0.01)
    assert np.allclose(model.A.detach().numpy(), a, rtol=0, atol=1e-15)
    assert np.allclose(model.B.detach().numpy(), b, rtol=0, atol=1e-15)


@pytest.mark.parametrize("x_eq", [(0.0, 0.0), (1.0, 0.0)])
def test_controller_drives_chain_at_placed_rate(x_eq: tuple[float, float]) -> None:
    dt, poles = 0.01, np.array([0.9, 0.8])
    model = linear_flnet(dt)
    # The paper's law without the integrator: its closed loop is exactly linear here.
    ctrl = model.controller(poles=poles, x_eq=x_eq, integral=False)
    assert isinstance(ctrl, LinearizingController)
    assert matched(ctrl.poles, poles) < 1e-8
    assert np.array_equal(ctrl.z_eq, np.asarray(x_eq))
    x0 = np.array([[2.0, -1.0], [-0.5, 3.0], [1.5, 0.5]])
    steps = 100
    result = simulate_closed_loop(chain_system(), ctrl, x0, steps * dt)
    err = result.x - np.asarray(x_eq)  # (N, K+1, 2)

    # The chain's solutions under a held input are quadratics in t, which RK4 integrates
    # exactly, and phi, alpha, beta, (A, B) are exact: the sampled error obeys
    # e[k+1] = (A + B K) e[k] (x_eq = (c, 0) is an equilibrium of both with u = 0) up to
    # rounding, amplified at most by ||(A + B K)^k|| ~ 10 here.
    m = np.linalg.matrix_power
    closed = model.A.detach().numpy() + model.B.detach().numpy() @ ctrl.K
    for k in (1, 10, 50, 100):
        expected = (m(closed, k) @ err[:, 0].T).T
        assert np.allclose(err[:, k], expected, rtol=0, atol=1e-10)

    # Decay rate: from step 60 the subdominant mode (0.8 / 0.9)^60 ~ 9e-4 of the dominant
    # one is negligible, so the norm shrinks by |p_dom|^40 over steps 60..100 to within 1%
    # (the two modes' eigenvectors are far from parallel, so their mix is only a small
    # multiple of that ratio).
    ratio = np.linalg.norm(err[:, 100], axis=1) / np.linalg.norm(err[:, 60], axis=1)
    assert np.allclose(ratio, 0.9**40, rtol=1e-2, atol=0)
    assert (np.abs(err[:, -1]).max(axis=1) < 1e-3 * np.abs(err[:, 0]).max(axis=1)).all()
    assert np.allclose(ctrl.predicted_equilibrium(), x_eq, rtol=0, atol=1e-12)


def test_controller_uses_alpha_and_beta() -> None:
    # True chain x2' = -3 x1 + 0.5 x2 + 2 u, exactly x[k+1] = Ad x + Bd u at dt with the input
    # held. With alpha = F x and beta = b its exact discrete linearisation is phi = id,
    # A = Ad + Bd F, B = b Bd; the sampled closed loop is then exactly linear again.
    dt, f_gain, beta = 0.01, np.array([[1.5, -0.25]]), 0.5
    a_d, b_d = zoh(np.array([[0.0, 1.0], [-3.0, 0.5]]), np.array([[0.0], [2.0]]), dt)
    pair = (a_d + b_d @ f_gain, beta * b_d)
    model = linear_flnet(dt, pair, alpha_gain=tuple(f_gain[0]), beta=beta)
    assert np.allclose(model.A.detach().numpy(), pair[0], rtol=0, atol=1e-12)
    assert np.allclose(model.B.detach().numpy(), pair[1], rtol=0, atol=1e-12)
    ctrl = model.controller(poles=[0.9, 0.85], x_eq=(1.0, 0.0), integral=False)
    x0 = np.array([[2.0, -1.0], [0.0, 1.0]])
    result = simulate_closed_loop(chain_system((-3.0, 0.5), gain=2.0), ctrl, x0, 1.0)
    closed = pair[0] + pair[1] @ ctrl.K
    err = result.x - np.array([1.0, 0.0])
    # RK4 at h = 1e-3 on rates ~ 2 /s: local error ~ (2h)^5 / 120 ~ 3e-16, rounding dominates.
    for k in (1, 30, 100):
        expected = (np.linalg.matrix_power(closed, k) @ err[:, 0].T).T
        assert np.allclose(err[:, k], expected, rtol=0, atol=1e-10)
    # x_eq = (1, 0) is held by u = -(-3 * 1) / 2 = 1.5 = alpha(x_eq), what the law gives there.
    u_eq = ctrl(np.array([[1.0, 0.0]]))
    assert np.allclose(u_eq, [1.5], rtol=0, atol=1e-12)
    assert np.allclose(ctrl.predicted_equilibrium(), (1.0, 0.0), rtol=0, atol=1e-10)


def test_controller_zero_gain_is_alpha() -> None:
    model = linear_flnet(0.01, alpha_gain=(1.5, -0.25), beta=0.5)
    ctrl = model.controller()
    x = torch.tensor([[1.0, 2.0], [-3.0, 0.5]], dtype=torch.float64)
    assert np.array_equal(ctrl.K, np.zeros((1, 2)))
    assert torch.allclose(ctrl(x), model.alpha(x), rtol=0, atol=1e-15)
    assert torch.equal(ctrl.v(x), torch.zeros(2, dtype=torch.float64))
    u_np = ctrl(x.numpy())  # numpy in, numpy out
    assert isinstance(u_np, np.ndarray) and u_np.dtype == np.float64
    # The chain's A has a double eigenvalue 1: no unique equilibrium of z[k+1] = A z.
    assert ctrl.predicted_equilibrium() is None


def test_controller_saturation_and_errors() -> None:
    model = linear_flnet(0.01)
    k = np.array([[-50.0, -10.0]])
    ctrl = LinearizingController(model, k, u_limit=2.0)
    x = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.01, 0.0]], dtype=torch.float64)
    assert torch.allclose(ctrl(x), torch.tensor([-2.0, 2.0, -0.5], dtype=torch.float64), atol=1e-12)
    with pytest.raises(FlinnError, match="at most one of K, poles and lqr"):
        model.controller(K=k, poles=[0.9, 0.8])
    with pytest.raises(FlinnError, match=r"\(1, 2\)"):
        LinearizingController(model, np.ones(4))
    with pytest.raises(FlinnError, match="x_eq"):
        model.controller(x_eq=(1.0, 2.0, 3.0))
    with pytest.raises(FlinnError, match="u_limit"):
        model.controller(u_limit=-1.0)
    with pytest.raises(FlinnError, match=r"shape \(batch, 2\)"):
        ctrl(torch.zeros(2, dtype=torch.float64))


def test_controller_on_float32_model() -> None:
    model = linear_flnet(0.01).float()
    ctrl = model.controller(poles=[0.9, 0.8], integral=False)
    assert matched(ctrl.poles, [0.9, 0.8]) < 1e-8
    u = ctrl(torch.tensor([[1.0, 0.0]], dtype=torch.float64))
    assert u.dtype == torch.float64 and u.shape == (1,)
