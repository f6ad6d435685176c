"""Controllers for m >= 2 inputs: design, integral action, saturation, reset, analytic loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import Tensor

from flinn.brunovsky import block_brunovsky_zoh
from flinn.errors import ControlError
from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.evaluation.control_targets import equilibrium_at_outputs
from flinn.feedback import (
    MultiAnalyticController,
    MultiServoController,
    TrustRegion,
    augment_integral,
    chain_outputs,
    controllability_rank,
    input_bounds,
    lqr_gain,
    place_gain,
    poles_from_continuous,
)
from flinn.systems.multi_input import MixedChains, TwoLinkArm

torch.set_num_threads(1)
DT = 0.05
# A hand-built two-input plant: the (2, 1) block chain with cross-coupling.
A_PLANT, B_PLANT = block_brunovsky_zoh((2, 1), DT)
A_PLANT = A_PLANT + np.array([[0.0, 0.0, 0.02], [0.01, 0.0, 0.0], [0.0, 0.03, 0.0]])
B_PLANT = B_PLANT + np.array([[0.0, 0.0], [0.0, 0.01], [0.0, 0.0]])


def matched(got: np.ndarray, want: np.ndarray) -> float:
    """Largest distance between sorted eigenvalue sets."""
    return float(np.abs(np.sort_complex(np.asarray(got)) - np.sort_complex(np.asarray(want))).max())


class IdentityServo(MultiServoController):
    """The servo law with ``z = x``, ``u = v``: a linear plant's own controller."""

    def __init__(self, region: TrustRegion | None = None, **options) -> None:  # noqa: ANN003
        region = region if region is not None else TrustRegion.unbounded(3, 2)
        super().__init__((A_PLANT, B_PLANT), DT, region, outputs=(0, 2), **options)

    def _phi(self, x: Tensor) -> Tensor:
        return x.clone()

    def _alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor]:
        batch = x.shape[0]
        return torch.zeros(batch, 2, dtype=x.dtype), torch.eye(2, dtype=x.dtype).expand(batch, 2, 2)

    def _jacobian(self, x: np.ndarray) -> np.ndarray:
        return np.eye(3)

    def _phi_inverse(self, z: np.ndarray) -> np.ndarray:
        return z


def run_linear(ctrl: IdentityServo, x0: np.ndarray, steps: int, d: np.ndarray) -> np.ndarray:
    """The plant ``x+ = A x + B (u + d)`` (a constant input disturbance) under ``ctrl``."""
    x = np.array(x0, dtype=np.float64)
    ctrl.reset(len(x))
    for _ in range(steps):
        x = x @ A_PLANT.T + (ctrl(x) + d) @ B_PLANT.T
    return x


def test_multi_input_design_tools() -> None:
    assert chain_outputs((2, 1)) == (0, 2) and chain_outputs((2, 2)) == (0, 2)
    poles = [0.9, 0.85, 0.8]
    k = place_gain((A_PLANT, B_PLANT), poles)
    assert k.shape == (2, 3)
    assert matched(np.linalg.eigvals(A_PLANT + B_PLANT @ k), poles) < 1e-8
    # A pole may repeat rank(B) = 2 times, not 3.
    k2 = place_gain((A_PLANT, B_PLANT), [0.9, 0.9, 0.8])
    assert matched(np.linalg.eigvals(A_PLANT + B_PLANT @ k2), [0.9, 0.9, 0.8]) < 1e-6
    with pytest.raises(ControlError, match="repeated 3 times"):
        place_gain((A_PLANT, B_PLANT), [0.9, 0.9, 0.9])
    # One integrator per output row.
    c = np.eye(3)[[0, 2]]
    a_aug, b_aug = augment_integral((A_PLANT, B_PLANT), c, DT)
    assert a_aug.shape == (5, 5) and b_aug.shape == (5, 2)
    assert np.array_equal(a_aug[3:, :3], DT * c) and np.array_equal(a_aug[3:, 3:], np.eye(2))
    assert controllability_rank((a_aug, b_aug)) == 5
    k_lqr = lqr_gain((a_aug, b_aug), np.eye(5), [1.0, 2.0])
    assert k_lqr.shape == (2, 5)
    assert np.abs(np.linalg.eigvals(a_aug + b_aug @ k_lqr)).max() < 1.0
    with pytest.raises(ControlError, match="positive definite"):
        lqr_gain((A_PLANT, B_PLANT), np.eye(3), [1.0, -1.0])


def test_integral_design_removes_a_constant_offset() -> None:
    d = np.array([0.3, -0.2])  # unknown to the controller
    x0 = np.array([[0.5, -0.2, 0.3], [-0.4, 0.1, -0.6]])
    poles = poles_from_continuous([-2.0, -2.5, -3.0], DT)
    with_int = IdentityServo(poles=poles)
    assert with_int.integral and with_int.K.shape == (2, 3) and with_int.K_i.shape == (2, 2)
    # n + m eigenvalues: the plant's three and two integrators at exp(-9 dt).
    want = np.append(poles, [math.exp(-9.0 * DT)] * 2)
    assert matched(with_int.poles, want) < 1e-6
    end = run_linear(with_int, x0, 600, d)
    assert np.abs(end[:, [0, 2]]).max() < 1e-6  # both outputs at their target
    without = IdentityServo(poles=poles, integral=False)
    end = run_linear(without, x0, 600, d)
    assert np.abs(end[:, [0, 2]]).max() > 1e-2  # a proportional loop keeps an offset
    # n + m poles place the whole augmented loop; a (m, n + m) K is used as given.
    full = IdentityServo(poles=want)
    assert np.allclose(full.K_i, with_int.K_i, rtol=1e-6, atol=1e-9)
    gain = np.hstack([with_int.K, with_int.K_i])
    assert np.array_equal(IdentityServo(K=gain).K_i, with_int.K_i)
    # LQR on the augmented pair also removes it.
    lqr = IdentityServo(lqr=(np.diag([10.0, 1.0, 10.0]), [1.0, 1.0]))
    assert np.abs(run_linear(lqr, x0, 1500, d)[:, [0, 2]]).max() < 1e-6


def test_per_input_saturation_and_flags() -> None:
    region = TrustRegion(
        np.array([-1.0, -1.0, -1.0]),
        np.array([1.0, 1.0, 1.0]),
        np.array([-0.5, -3.0]),
        np.array([0.5, 3.0]),
    )
    assert region.m == 2
    poles = poles_from_continuous([-2.0, -2.5, -3.0], DT)
    ctrl = IdentityServo(region=region, poles=poles, u_limit=[1.0, 2.0])
    assert np.array_equal(ctrl.u_bounds[0], [-1.0, -2.0])
    x = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 0.0, -0.01]])
    raw = x @ ctrl.K.T  # v = K x (no feed-forward needed: z_eq = 0), u = v
    u = ctrl(x)
    assert u.shape == (3, 2)
    assert np.allclose(u, np.clip(raw, [-1.0, -2.0], [1.0, 2.0]), rtol=0, atol=1e-12)
    flags = ctrl.last_flags
    assert flags.saturated.shape == (3, 2) and flags.u_outside.shape == (3, 2)
    assert np.array_equal(flags.saturated, np.abs(raw) > [1.0, 2.0])
    assert flags.saturated[1].all() and not flags.saturated[0].any()
    assert np.array_equal(flags.u_outside, np.abs(raw) > [0.5, 3.0])
    assert flags.x_outside[1, 0] and not flags.x_outside[2].any()
    assert np.array_equal(flags.out_of_domain, flags.x_outside.any(1) | flags.u_outside.any(1))
    # While input j is clipped, an integrator pushing it further out is frozen.
    q = ctrl.integrator
    assert q[0].tolist() == [0.0, 0.0] and q[2, 1] == pytest.approx(-0.01 * DT, rel=1e-12)
    # The default is each input's training range.
    lo, hi = IdentityServo(region=region, poles=poles).u_bounds
    assert lo.tolist() == [-0.5, -3.0] and hi.tolist() == [0.5, 3.0]


def test_input_bounds_multi_forms() -> None:
    region = TrustRegion.unbounded(3, 2)
    assert [b.tolist() for b in input_bounds(None, region, 2)] == [
        [-np.inf] * 2,
        [np.inf] * 2,
    ]
    assert [b.tolist() for b in input_bounds(2.0, region, 2)] == [[-2.0, -2.0], [2.0, 2.0]]
    assert [b.tolist() for b in input_bounds((1, 3), region, 2)] == [[-1.0, -3.0], [1.0, 3.0]]
    lo_hi = input_bounds([[-1.0, 0.0], [2.0, 5.0]], region, 2)
    assert [b.tolist() for b in lo_hi] == [[-1.0, 0.0], [2.0, 5.0]]
    for bad in (-1.0, (1.0, 0.0), (1.0, 2.0, 3.0), [[1.0, 0.0], [0.0, 5.0]], "x"):
        with pytest.raises(ControlError, match="u_limit"):
            input_bounds(bad, region, 2)


def test_reset_isolates_parallel_loops() -> None:
    poles = poles_from_continuous([-2.0, -2.5, -3.0], DT)
    ctrl = IdentityServo(poles=poles)
    x = np.array([[0.5, -0.2, 0.3], [-0.4, 0.1, -0.6]])
    ctrl.reset(2)
    together = [ctrl(x + 0.1 * k) for k in range(5)]
    alone = []
    for i in range(2):
        ctrl.reset(1)
        alone.append([ctrl(x[i : i + 1] + 0.1 * k)[0] for k in range(5)])
    for k in range(5):
        for i in range(2):
            assert np.array_equal(together[k][i], alone[i][k])
    assert ctrl.integrator.shape == (1, 2)
    ctrl.reset(2)
    assert np.array_equal(ctrl.integrator, np.zeros((2, 2)))
    with pytest.raises(ControlError, match=r"reset\(3\)"):
        ctrl(np.zeros((3, 3)))
    with pytest.raises(ControlError, match="outputs"):
        MultiServoController((A_PLANT, B_PLANT), DT, TrustRegion.unbounded(3, 2), outputs=(0, 0))


@pytest.mark.parametrize("system", [TwoLinkArm(), MixedChains()], ids=["arm", "mixed"])
def test_exact_analytic_controller_gives_the_designed_linear_loop(system) -> None:  # noqa: ANN001
    dt = 0.005
    chains = system.indices
    per_chain = {(2, 2): [-3.0, -4.0, -3.0, -4.0], (2, 1): [-3.0, -4.0, -5.0]}[chains]
    poles = poles_from_continuous(per_chain, dt)
    values = {(2, 2): (-1.2, 0.5), (2, 1): (1.0, 0.5)}[chains]
    x_eq, u_eq = equilibrium_at_outputs(system, values)
    rate = system.dynamics(torch.as_tensor(x_eq)[None], torch.as_tensor(u_eq)[None])
    assert float(rate.abs().max()) < 1e-9
    ctrl = MultiAnalyticController(system, dt, poles=poles, x_eq=x_eq, u_limit=math.inf)
    a, b = block_brunovsky_zoh(chains, dt)
    closed = a + b @ ctrl.K
    assert matched(np.linalg.eigvals(closed), poles) < 1e-9
    # At the equilibrium the exact law returns the equilibrium input.
    assert np.allclose(ctrl(x_eq[None])[0], u_eq, rtol=0, atol=1e-9)
    offset = 1e-3 * np.array([1.0, -1.0, 0.5, 0.2][: system.n])
    run = simulate_closed_loop(system, ctrl, (x_eq + offset)[None], 1.0, substeps=4)
    z = ctrl.linearization.phi(torch.as_tensor(run.x[0])).numpy() - ctrl.z_eq
    want = [z[0]]
    for _ in range(len(z) - 1):
        want.append(closed @ want[-1])
    err = np.abs(z - np.array(want)).max()
    size = np.abs(z[0]).max()
    # The loop on the true plant follows the designed discrete loop to 3 % of the offset
    # (u, not v, is held over a period: an O(dt) mismatch; 1.4 % measured on the arm).
    assert err < 3e-2 * size, (err, size)
    assert np.abs(z[-1]).max() < 0.5 * size  # and it decays, as the designed loop
