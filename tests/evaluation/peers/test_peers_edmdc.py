"""EDMDc against pykoopman's published formulation, on a problem with a closed-form answer.

pykoopman's ``EDMDc._fit_with_unknown_b`` (dynamicslab/pykoopman, regression/_edmdc.py):
with ``V = [Psi(X)^T; U^T]`` and ``W = Psi(X')^T`` (samples as columns),
``M = W V^T pinv(V V^T)``, ``A = M[:, :p]``, ``B = M[:, p:]``. Its Gaussian RBF observable is
``exp(-kernel_width^2 |x - c|^2)``, after the state itself (``include_state=True``).

The test system closes exactly on ``psi = (x1, x2, x1^2)``:
``x1' = a x1``, ``x2' = c x2 + d x1^2 + b u``, so ``x1'^2 = a^2 x1^2`` and
``K = [[a, 0, 0], [0, c, d], [0, 0, a^2]]``, ``L = [0, b, 0]``.
"""

from __future__ import annotations

import numpy as np
import torch

from flinn.data import Dataset
from flinn.evaluation.peers import EDMDc, LiftedEDMDc
from flinn.evaluation.peers.dictionaries import monomial_powers, rbf_dictionary
from flinn.evaluation.peers.edmdc import edmdc_operator

torch.set_num_threads(1)

A, B, C, D = 0.9, 0.5, 0.8, 0.3


def closed_data(seed: int = 0, trajectories: int = 5, samples: int = 30) -> Dataset:
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, size=(trajectories, samples))
    x = np.empty((trajectories, samples, 2))
    x[:, 0] = rng.uniform(-1, 1, size=(trajectories, 2))
    for k in range(samples - 1):
        x1, x2 = x[:, k, 0], x[:, k, 1]
        x[:, k + 1, 0] = A * x1
        x[:, k + 1, 1] = C * x2 + D * x1**2 + B * u[:, k]
    return Dataset(x, u, dt=0.1)


def _pairs(data: Dataset):  # noqa: ANN202
    x = data.x[:, :-1].reshape(-1, 2)
    return x, data.u[:, :-1].reshape(-1), data.x[:, 1:].reshape(-1, 2)


def _psi(x: np.ndarray) -> np.ndarray:
    return np.column_stack([x[:, 0], x[:, 1], x[:, 0] ** 2])


def test_operator_is_pykoopmans_formula_and_the_closed_form() -> None:
    x, u, x_next = _pairs(closed_data())
    psi, psi_next = _psi(x), _psi(x_next)
    k, l_vec = edmdc_operator(psi, u, psi_next)
    # pykoopman, written out: samples as columns.
    v = np.vstack([psi.T, u[None, :]])
    w = psi_next.T
    m = w @ v.T @ np.linalg.pinv(v @ v.T)
    np.testing.assert_allclose(k, m[:, :3], rtol=0, atol=1e-10)
    np.testing.assert_allclose(l_vec, m[:, 3], rtol=0, atol=1e-10)
    k_exact = np.array([[A, 0, 0], [0, C, D], [0, 0, A**2]])
    np.testing.assert_allclose(k, k_exact, rtol=0, atol=1e-9)
    np.testing.assert_allclose(l_vec, [0, B, 0], rtol=0, atol=1e-9)


def test_ridge_shrinks_towards_zero() -> None:
    x, u, x_next = _pairs(closed_data())
    k0, _ = edmdc_operator(_psi(x), u, _psi(x_next))
    k1, _ = edmdc_operator(_psi(x), u, _psi(x_next), ridge=1.0)
    assert np.linalg.norm(k1) < np.linalg.norm(k0)


def test_both_rollouts_are_exact_when_the_dictionary_closes() -> None:
    data = closed_data(seed=1)
    test = closed_data(seed=2)
    grid = [{"dictionary": "poly", "degree": 2, "ridge": 0.0}]
    for peer in (EDMDc(grid=grid), LiftedEDMDc(grid=grid)):
        prediction = peer.fit(data).predict(test)
        assert not prediction.blown_up.any()
        for p, t in zip(prediction.x_hat, test, strict=True):
            np.testing.assert_allclose(p, t.x, rtol=0, atol=1e-8)


def test_rbf_features_are_pykoopmans_gaussians() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 2)) * [3.0, 0.5] + [1.0, -2.0]
    d = rbf_dictionary(x, centers=7, width=0.8, seed=1)
    psi = d.lift(torch.from_numpy(x)).numpy()
    s = (x - x.mean(axis=0)) / x.std(axis=0)
    kernel_width = 1.0 / 0.8
    gauss = np.stack(
        [np.exp(-(kernel_width**2) * ((s - c) ** 2).sum(axis=1)) for c in d.centers], axis=1
    )
    np.testing.assert_allclose(psi[:, :2], s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(psi[:, 2:9], gauss, rtol=0, atol=1e-12)
    np.testing.assert_allclose(psi[:, 9], 1.0, rtol=0, atol=0)
    np.testing.assert_allclose(d.read(torch.from_numpy(psi)).numpy(), x, rtol=0, atol=1e-12)


def test_monomials_cover_every_degree() -> None:
    assert monomial_powers(3, 3).shape == (6 + 10, 3)
    assert set(monomial_powers(3, 3).sum(axis=1).tolist()) == {2, 3}


def test_selection_uses_the_validation_split_and_refits_on_everything() -> None:
    data = closed_data(seed=3, trajectories=6)
    train, validation = data.split(0.33, seed=0)
    grid = [
        {"dictionary": "poly", "degree": 1, "ridge": 0.0},  # cannot express x1^2: worse
        {"dictionary": "poly", "degree": 2, "ridge": 0.0},
    ]
    peer = EDMDc(grid=grid).fit(train, validation)
    assert peer.hyperparameters == grid[1]
    assert [s[0] for s in peer.selection.scores] == grid
    assert peer.selection.scores[1][2] < 1e-8 < peer.selection.scores[0][2]
