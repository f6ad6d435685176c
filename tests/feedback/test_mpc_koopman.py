"""Koopman MPC on the EDMDc peer: on a linear plant its lifted model is the plant itself, so
with the learned MPC's QP it is the learned MPC of the exact model: the LQR away from the
limits, the same constrained answer at them, and the input limits hold exactly."""

from __future__ import annotations

import control
import numpy as np
import pytest
import torch
from test_mpc import DT, Q, R, identity_flnet, step_plant

from flinn.data import Dataset
from flinn.evaluation.koopman_mpc import KoopmanMPC, lifted_model
from flinn.evaluation.peers import make_peer
from flinn.feedback.mpc import MPCController
from flinn.models import brunovsky_zoh

pytest.importorskip("daqp")
torch.set_num_threads(1)


def linear_peer(dictionary: dict) -> object:
    """EDMDc fit on 8 random-input runs of the double integrator at ``DT`` (exact data)."""
    rng = np.random.default_rng(0)
    xs, us = [], []
    for _ in range(8):
        x = [rng.uniform(-2, 2, 2) + 0.5]  # a mean away from 0: an affine term in z
        u = rng.uniform(-1, 1, 30)
        for uk in u[:-1]:
            x.append(step_plant(x[-1][None], np.array([uk]))[0])
        xs.append(np.array(x))
        us.append(u)
    data = Dataset(np.stack(xs), np.stack(us), DT)
    return make_peer("edmdc", grid=[dictionary]).fit(data)


def test_the_lifted_model_of_a_linear_plant_is_the_plant() -> None:
    peer = linear_peer({"dictionary": "poly", "degree": 1, "ridge": 0.0})
    a, b, c = lifted_model(peer)
    d = peer.dictionary  # z = (x - mean) / std: A, B, c are the plant's in those units
    a_x, b_x = brunovsky_zoh(2, DT)
    scale = np.diag(d.std)
    assert np.allclose(scale @ a @ np.linalg.inv(scale), a_x, atol=1e-9)
    assert np.allclose(scale @ b, b_x, atol=1e-9)
    assert np.allclose(scale @ c, a_x @ d.mean - d.mean, atol=1e-9)


@pytest.mark.parametrize("u_max", [100.0, 0.4])
def test_koopman_mpc_equals_the_learned_mpc_of_the_exact_model(u_max: float) -> None:
    peer = linear_peer({"dictionary": "poly", "degree": 1, "ridge": 0.0})
    koopman = KoopmanMPC(peer, DT, 1.0, Q, R, (-u_max, u_max))
    learned = MPCController(identity_flnet(), 1.0, Q, R, u_limits=u_max)
    k_lqr = control.dlqr(*brunovsky_zoh(2, DT), Q, R)[0]
    x = np.array([[3.0, 0.0], [-0.3, 0.8]])
    koopman.reset(2)
    learned.reset(2)
    saturated = False
    for _ in range(20):
        u = koopman(x)
        assert np.allclose(u, learned(x), atol=1e-6)
        assert np.all(np.abs(u) <= u_max)
        assert not koopman.last_flags.fallback.any()
        if u_max > 10:
            assert np.allclose(u, -(x @ k_lqr.T)[:, 0], atol=1e-6)
        saturated |= bool(koopman.last_flags.saturated.any())
        x = step_plant(x, u)
    assert saturated == (u_max < 10)  # the small limit binds, the large one never


def test_a_nonlinear_dictionary_keeps_the_limits_and_reaches_the_target() -> None:
    rbf = {"dictionary": "rbf", "centers": 10, "width": 1.0, "seed": 0, "ridge": 1e-8}
    peer = linear_peer(rbf)
    ctrl = KoopmanMPC(peer, DT, 1.0, Q, R, (-0.5, 0.5), x_limits={1: 0.6})
    x = np.array([[2.0, 0.0]])
    peak = 0.0
    for _ in range(150):
        u = ctrl(x)
        assert abs(float(u[0])) <= 0.5
        x = step_plant(x, u)
        peak = max(peak, abs(float(x[0, 1])))
    # The lifted model is not exact any more (the RBFs' own dynamics are fitted), so the
    # limit holds in the model, and on the plant within 1 % of its width.
    assert 0.55 < peak <= 0.6 + 0.01 * 1.2
    # It comes to rest near the target (the input-disturbance estimate leaves a small
    # offset where the lifted model's error is not in the range of B: 0.04 here).
    assert abs(float(x[0, 1])) < 1e-3 and abs(float(x[0, 0])) < 0.05 * 2.0
