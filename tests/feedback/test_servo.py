"""The servo law: integral action, feed-forward, reset, trust region, LQR, analytic twin."""

from __future__ import annotations

import control
import numpy as np
import pytest
import torch
from test_feedback import chain_system, linear_flnet, matched

from flinn import FLNet  # the model flinn hands out: the network with .controller
from flinn.errors import ControlError
from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.feedback import (
    AnalyticController,
    TrustRegion,
    augment_integral,
    controllability_rank,
    lqr_gain,
    place_gain,
)
from flinn.models import ModelConfig, brunovsky_zoh
from flinn.systems import FunctionSystem

torch.set_num_threads(1)

DT = 0.01


def test_augment_integral_and_place() -> None:
    a, b = brunovsky_zoh(2, DT)
    a_aug, b_aug = augment_integral((a, b), [1.0, 0.0], DT)
    assert np.allclose(a_aug[:2, :2], a, rtol=0, atol=0)
    assert np.allclose(a_aug[2], [DT, 0.0, 1.0], rtol=0, atol=0)
    assert np.allclose(b_aug[:, 0], [b[0, 0], b[1, 0], 0.0], rtol=0, atol=0)
    assert controllability_rank((a_aug, b_aug)) == 3
    k = place_gain((a_aug, b_aug), [0.9, 0.85, 0.8])
    assert matched(np.linalg.eigvals(a_aug + b_aug @ k), [0.9, 0.85, 0.8]) < 1e-8
    # Integrating x2 (the derivative of x1) adds a zero at z = 1: not controllable.
    assert controllability_rank(augment_integral((a, b), [0.0, 1.0], DT)) == 2
    with pytest.raises(ControlError, match="output row"):
        augment_integral((a, b), [1.0], DT)


def test_lqr_gain_is_dlqr_in_flinn_sign() -> None:
    a, b = brunovsky_zoh(2, DT)
    q, r = np.diag([4.0, 1.0]), 0.5
    k = lqr_gain((a, b), q, r)
    k_pc, _, _ = control.dlqr(a, b, q, np.array([[r]]))
    assert np.allclose(k, -k_pc, rtol=1e-12, atol=0)
    assert (np.abs(np.linalg.eigvals(a + b @ k)) < 1).all()
    with pytest.raises(ControlError, match="symmetric"):
        lqr_gain((a, b), np.array([[1.0, 1.0], [0.0, 1.0]]), 1.0)
    with pytest.raises(ControlError, match="semi-definite"):
        lqr_gain((a, b), np.diag([1.0, -1.0]), 1.0)
    with pytest.raises(ControlError, match="R"):
        lqr_gain((a, b), q, 0.0)


def test_integral_action_removes_a_constant_offset() -> None:
    # The model is the exact chain x1' = x2, x2' = u, but the plant has a constant
    # disturbance x2' = u - 0.5: without an integrator the loop settles off target.
    model = linear_flnet(DT)
    plant = chain_system()

    def f(x: torch.Tensor) -> torch.Tensor:
        push = torch.stack([torch.zeros_like(x[:, 0]), torch.full_like(x[:, 0], 0.5)], dim=1)
        return plant.f(x) - push

    disturbed = FunctionSystem(f, plant.g, dim=2, name="disturbed")
    x_eq = (1.0, 0.0)
    x0 = np.array([[0.0, 0.0], [2.0, -1.0]])
    plain = model.controller(poles=[0.9, 0.85], x_eq=x_eq, integral=False)
    servo = model.controller(poles=[0.9, 0.85, 0.8], x_eq=x_eq)
    assert servo.integral and servo.poles.shape == (3,)
    offset_plain = simulate_closed_loop(disturbed, plain, x0, 6.0).x[:, -1] - x_eq
    offset_servo = simulate_closed_loop(disturbed, servo, x0, 6.0).x[:, -1] - x_eq
    # Plain: u = K (x - x_eq) must supply 0.5, so x1 settles 0.5 / |K_1| off.
    expected = 0.5 / abs(plain.K[0, 0])
    assert np.allclose(np.abs(offset_plain[:, 0]), expected, rtol=1e-3, atol=0)
    # With the integrator the poles (0.8-0.9 per 10 ms) leave ~0.9^600 ~ 1e-27 after 6 s.
    assert np.abs(offset_servo).max() < 1e-8


def test_default_integral_pole_and_design_options() -> None:
    model = linear_flnet(DT)
    ctrl = model.controller(poles=[0.9, 0.8])  # n poles: integrator added
    s = np.log(np.sort(ctrl.poles.real)) / DT
    # The integrator at three times the fastest plant rate: 0.8^3.
    assert np.allclose(s, np.log([0.8**3, 0.8, 0.9]) / DT, rtol=1e-8, atol=0)
    k_only = model.controller(K=np.array([[-50.0, -10.0]]), integral=True, integral_pole=0.5)
    plant = np.linalg.eigvals(
        model.A.detach().numpy() + model.B.detach().numpy() @ [[-50.0, -10.0]]
    )
    assert matched(k_only.poles, np.append(plant, 0.5)) < 1e-8
    with pytest.raises(ControlError, match="integrator"):
        model.controller(poles=[0.9, 0.8, 0.7], integral=False)
    with pytest.raises(ControlError, match="needs a design"):
        model.controller(integral=True)


def test_reset_isolates_parallel_loops() -> None:
    model = linear_flnet(DT)
    ctrl = model.controller(poles=[0.95, 0.9], x_eq=(1.0, 0.0))
    a = np.array([[0.0, 0.0]])
    b = np.array([[2.0, -1.0]])
    both = simulate_closed_loop(chain_system(), ctrl, np.vstack([a, b]), 0.5)
    alone_a = simulate_closed_loop(chain_system(), ctrl, a, 0.5)
    alone_b = simulate_closed_loop(chain_system(), ctrl, b, 0.5)
    # Each loop's integrator sees only its own error: batching changes nothing.
    assert np.allclose(both.u[0], alone_a.u[0], rtol=0, atol=1e-12)
    assert np.allclose(both.u[1], alone_b.u[0], rtol=0, atol=1e-12)
    # By hand: one call integrates, reset clears, a batch mismatch is an error.
    ctrl.reset(2)
    x = np.array([[0.0, 0.0], [1.0, 0.0]])
    first = ctrl(x)
    assert np.allclose(ctrl.integrator, [-DT, 0.0], rtol=0, atol=1e-15)
    second = ctrl(x)
    assert second[0] != first[0] and second[1] == first[1]
    ctrl.reset(2)
    assert np.array_equal(ctrl.integrator, [0.0, 0.0])
    assert np.array_equal(ctrl(x), first)
    with pytest.raises(ControlError, match=r"reset\(3\)"):
        ctrl(np.zeros((3, 2)))


def test_bad_states_are_errors_not_nan_inputs() -> None:
    ctrl = linear_flnet(DT).controller(poles=[0.9, 0.8])
    with pytest.raises(ControlError, match=r"not finite in rows \[1\]"):
        ctrl(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ControlError, match=r"shape \(batch, 2\)"):
        ctrl(np.zeros((2, 3)))
    with pytest.raises(ControlError, match="x_ref"):
        ctrl(np.zeros((2, 2)), x_ref=np.zeros(3))


def bounded_model() -> FLNet:
    model = linear_flnet(DT)
    with torch.no_grad():
        model.x_min.copy_(torch.tensor([-1.0, -2.0]))
        model.x_max.copy_(torch.tensor([1.0, 2.0]))
        model.u_min.fill_(-0.5)
        model.u_max.fill_(1.0)
    return model


def test_saturation_defaults_to_training_range_and_flags() -> None:
    model = bounded_model()
    k = np.array([[-10.0, 0.0]])  # u = -10 x1
    ctrl = model.controller(K=k)
    assert ctrl.u_bounds == (-0.5, 1.0)
    x = np.array([[0.01, 0.0], [0.2, 0.0], [-0.5, 0.0], [1.5, 0.0], [0.0, -3.0]])
    u = ctrl(x)
    assert np.allclose(u, [-0.1, -0.5, 1.0, -0.5, 0.0], rtol=0, atol=1e-12)
    flags = ctrl.last_flags
    assert np.array_equal(flags.saturated, [False, True, True, True, False])
    assert np.array_equal(flags.u_outside, [False, True, True, True, False])
    assert np.array_equal(flags.x_outside, [[False, False]] * 3 + [[True, False], [False, True]])
    assert np.array_equal(flags.out_of_domain, [False, True, True, True, True])
    # Widened by the user: no clipping, but the flag still says "outside the training range".
    wide = model.controller(K=k, u_limit=10.0)
    assert np.allclose(wide(x), [-0.1, -2.0, 5.0, -10.0, 0.0], rtol=0, atol=1e-12)
    assert np.array_equal(wide.last_flags.saturated, [False, False, False, True, False])
    assert np.array_equal(wide.last_flags.u_outside, [False, True, True, True, False])
    free = model.controller(K=k, u_limit=np.inf)
    assert free.u_bounds == (-np.inf, np.inf)
    asym = model.controller(K=k, u_limit=(-0.1, 0.3))
    assert np.allclose(asym(x[:3]), [-0.1, -0.1, 0.3], rtol=0, atol=1e-12)
    with pytest.raises(ControlError, match="lo < hi"):
        model.controller(K=k, u_limit=(1.0, 0.0))
    with pytest.warns(UserWarning, match="outside the model's training box"):
        model.controller(K=k, x_eq=(5.0, 0.0))


def test_integrator_does_not_wind_up_while_saturated() -> None:
    model = bounded_model()
    ctrl = model.controller(poles=[0.9, 0.85], x_eq=(0.9, 0.0))
    ctrl.reset(1)
    for _ in range(50):
        ctrl(np.array([[-0.9, 0.0]]))  # far below target: u pinned at u_max
        assert ctrl.last_flags.saturated[0]
    assert ctrl.integrator[0] == 0.0


def test_training_domain_stored_and_old_state_dicts_load() -> None:
    model = FLNet(2, DT, ModelConfig(coupling_hidden=(4,), alpha_hidden=(4,), beta_hidden=(4,)))
    region = TrustRegion.of_model(model)
    assert not region.known and region.u_max == np.inf
    x = torch.tensor([[[0.0, -1.0], [2.0, 3.0]]])
    u = torch.tensor([[-0.5, 0.25]])
    model.from_data_statistics(x, u)
    region = TrustRegion.of_model(model)
    assert np.allclose(region.x_min, [0.0, -1.0]) and np.allclose(region.x_max, [2.0, 3.0])
    assert (region.u_min, region.u_max) == (-0.5, 0.25)
    old = {
        k: v for k, v in model.state_dict().items() if k not in ("x_min", "x_max", "u_min", "u_max")
    }
    again = FLNet(2, DT, ModelConfig(coupling_hidden=(4,), alpha_hidden=(4,), beta_hidden=(4,)))
    again.load_state_dict(old, strict=True)
    assert not TrustRegion.of_model(again).known
    again.load_state_dict(model.state_dict(), strict=True)
    assert TrustRegion.of_model(again).u_min == -0.5


def test_lqr_design_in_state_coordinates() -> None:
    model = linear_flnet(DT)
    q, r = np.diag([10.0, 1.0]), 0.1
    ctrl = model.controller(lqr=(q, r))
    # phi = identity, beta = 1: the weights pass through unchanged, the integrator gets
    # Q[0, 0].
    a_aug, b_aug = augment_integral(brunovsky_zoh(2, DT), [1.0, 0.0], DT)
    k_ref = lqr_gain((a_aug, b_aug), np.diag([10.0, 1.0, 10.0]), r)
    assert np.allclose(np.append(ctrl.K[0], ctrl.k_i), k_ref[0], rtol=1e-9, atol=0)
    plain = model.controller(lqr=(q, r), integral=False)
    assert np.allclose(plain.K, lqr_gain(brunovsky_zoh(2, DT), q, r), rtol=1e-9, atol=0)


@pytest.mark.parametrize("r", [np.diag([1.0, 100.0]), np.ones((1, 2)), [0.1, 0.2]])
def test_lqr_refuses_an_input_weight_of_more_than_one_entry(r: object) -> None:
    """One input has one weight: a larger R is a mistake, never cut to its first entry."""
    with pytest.raises(ControlError, match="one positive number"):
        linear_flnet(DT).controller(lqr=(np.eye(2), r))
    assert linear_flnet(DT).controller(lqr=(np.eye(2), [[0.1]])).K.shape == (1, 2)


def test_x_eq_errors_name_what_is_wrong_with_it() -> None:
    model = linear_flnet(DT)
    with pytest.raises(ControlError, match="x_eq must be finite, got \\[nan, 0.0\\]"):
        model.controller(poles=[0.9, 0.8], x_eq=[float("nan"), 0.0])
    with pytest.raises(ControlError, match="x_eq must be a state of 2 values, got 3"):
        model.controller(poles=[0.9, 0.8], x_eq=[0.0, 0.0, 0.0])


def test_analytic_controller_matches_the_exact_learned_one() -> None:
    # For the chain, the analytic linearization is phi = id, alpha = 0, beta = 1: the same
    # law as the hand-built exact model, so the inputs agree to rounding.
    model = linear_flnet(DT)
    poles = [0.95, 0.9]
    learned = model.controller(poles=poles, x_eq=(1.0, 0.0))
    analytic = AnalyticController(chain_system(), DT, poles=poles, x_eq=(1.0, 0.0), integral=True)
    x0 = np.array([[0.0, 0.0], [2.0, -1.0]])
    a = simulate_closed_loop(chain_system(), learned, x0, 0.5)
    b = simulate_closed_loop(chain_system(), analytic, x0, 0.5)
    assert np.allclose(a.u, b.u, rtol=0, atol=1e-9)
    assert not AnalyticController(chain_system(), DT, poles=poles).integral


def test_trust_region_flags_of_logged_samples() -> None:
    region = TrustRegion.of_model(bounded_model())
    x = np.array([[[0.0, 0.0], [2.0, 0.0]], [[0.0, -2.5], [0.5, 0.5]]])  # (2, 2, n)
    u = np.array([[0.0, 0.0], [0.0, 1.5]])
    flags = region.flags(x, u)
    assert np.array_equal(flags.out_of_domain, [[False, True], [True, True]])
    assert np.array_equal(flags.u_outside, [[False, False], [False, True]])
    assert region.to_dict()["u_min"] == -0.5
    assert TrustRegion.unbounded(2).to_dict()["x_max"] == [None, None]
    with pytest.raises(ControlError, match="leading shape"):
        region.flags(x, u[:, :1])
