"""SINDYc: pysindy's regression, flinn's torch library and batched RK4, the linearization."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flinn.analytic import AnalyticLinearization
from flinn.data import Dataset
from flinn.evaluation.baseline import evaluate_analytic
from flinn.evaluation.peers import DiscreteSINDYc, SINDYc, SINDYcLinearization
from flinn.evaluation.peers.sindyc import AffineFeatures, _library
from flinn.generation import simulate_dataset
from flinn.systems import FunctionSystem

ps = pytest.importorskip("pysindy")
torch.set_num_threads(1)


def _f(x: torch.Tensor) -> torch.Tensor:
    return torch.stack([x[:, 1] - 0.25 * x[:, 0] ** 3, -0.5 * x[:, 0]], dim=1)


def _g(x: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.zeros_like(x[:, 0]), 1.0 + 0.2 * x[:, 0]], dim=1)


#: Polynomial and control-affine, inside a degree-3 library: SINDYc can find it exactly.
POLY = FunctionSystem(_f, _g, dim=2, name="poly", box=([-2, -2], [2, 2]))
EXACT = {"degree": 3, "fourier": 0, "threshold": 0.02}


@pytest.fixture(scope="module")
def data() -> Dataset:
    return simulate_dataset(POLY, trajectories=4, duration=0.5, rate=1000.0, seed=1)


@pytest.fixture(scope="module")
def fitted(data: Dataset) -> SINDYc:
    return SINDYc(grid=[EXACT]).fit(data)


@pytest.mark.parametrize("products", [False, True])
def test_torch_library_is_pysindys_column_for_column(products: bool) -> None:
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(50, 3)), rng.normal(size=50)
    library = _library(ps, 3, degree=3, fourier=2, products=products)
    library.fit(np.column_stack([x, u]))
    libs = library.libraries
    features = AffineFeatures(
        libs[0].powers_, libs[-2].powers_, fourier=2, powers_p=libs[2].powers_ if products else None
    )
    ours = features(torch.from_numpy(x), torch.from_numpy(u)).numpy()
    theirs = np.asarray(library.transform(np.column_stack([x, u])))
    # 20 monomials, 12 waves (+ 12 x 9 products), 10 input gains.
    assert ours.shape == (50, 20 + 12 + (108 if products else 0) + 10)
    np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12)


def test_products_identify_a_state_times_a_sine() -> None:
    # C1's structure, x2' = u + d x1 sin(x2): outside polynomials, inside the products.
    def f(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([x[:, 1] - 0.25 * x[:, 0] ** 3, -0.25 * x[:, 0] * torch.sin(x[:, 1])], 1)

    def g(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])], dim=1)

    system = FunctionSystem(f, g, dim=2, box=([-3, -3], [3, 3]))
    data = simulate_dataset(system, trajectories=10, duration=1.0, rate=500.0, seed=2)
    hp = {"degree": 3, "fourier": 1, "products": True, "threshold": 0.05}
    peer = SINDYc(grid=[hp]).fit(data)
    x = torch.tensor(np.random.default_rng(4).uniform(-3, 3, size=(20, 2)))
    np.testing.assert_allclose(peer.f(x).numpy(), f(x).numpy(), rtol=0, atol=5e-3)
    assert sum(c != 0 for c in peer.coefficients.ravel()) == 4  # x2, x1^3, x1 sin(x2), u


def test_recovers_a_polynomial_control_affine_system(fitted: SINDYc) -> None:
    x = torch.tensor(np.random.default_rng(1).uniform(-2, 2, size=(20, 2)))
    # Centred differences at 1 kHz: the coefficients are right to O(dt^2) and round-off.
    np.testing.assert_allclose(fitted.f(x).numpy(), _f(x).numpy(), rtol=0, atol=2e-3)
    np.testing.assert_allclose(fitted.g(x).numpy(), _g(x).numpy(), rtol=0, atol=2e-3)
    assert sum(c != 0 for c in fitted.coefficients.ravel()) == 5  # x2, x1^3, x1, u, x1 u


def test_batched_rk4_matches_pysindy_simulate(fitted: SINDYc, data: Dataset) -> None:
    # The logged input held over each period; here it jumps once, at sample 10 (LSODA meets
    # a jump at every period otherwise, and takes a minute).
    u = np.repeat(data.u[:2, [0, 10]], [10, 11], axis=1)
    short = Dataset(data.x[:2, :21], u, data.dt)
    ours = fitted.predict(short)
    assert not ours.blown_up.any()
    for i, t in enumerate(short):

        def hold(tt: float, u: np.ndarray = t.u) -> np.ndarray:
            return np.array([u[min(int(tt / short.dt + 1e-9), len(u) - 1)]])

        theirs = fitted.model.simulate(
            t.x[0], short.times, u=hold, integrator_kws={"rtol": 1e-10, "atol": 1e-10}
        )
        np.testing.assert_allclose(ours.x_hat[i], theirs, rtol=0, atol=1e-7)
    # Given the array itself, pysindy interpolates u cubically and drops the last sample.
    constant = Dataset(data.x[:1, :21], np.full((1, 21), data.u[0, 0]), data.dt)
    with pytest.warns(UserWarning, match="Last time point dropped"):
        cubic = fitted.model.simulate(constant.x[0, 0], constant.times, u=constant.u[0])
    assert cubic.shape == (20, 2)
    np.testing.assert_allclose(fitted.predict(constant).x_hat[0][:20], cubic, atol=1e-7)


def test_discrete_sindy_regresses_the_scaled_increment(data: Dataset, fitted: SINDYc) -> None:
    peer = DiscreteSINDYc(grid=[EXACT]).fit(data)
    # The threshold means what it means in continuous time: x1's equation (no input) is the
    # same. (x2's is not: u varies within a period, which a map from u[k] cannot know.)
    np.testing.assert_allclose(peer.coefficients[0], fitted.coefficients[0], rtol=0, atol=1e-3)
    short = Dataset(data.x[:2, :30], data.u[:2, :30], data.dt)
    prediction = peer.predict(short)
    for p, t in zip(prediction.x_hat, short, strict=True):
        manual = [t.x[0]]
        for k in range(len(t.u) - 1):
            step = peer.model.predict(manual[-1][None, :], u=np.array([[t.u[k]]]))[0]
            manual.append(manual[-1] + short.dt * step)
        np.testing.assert_allclose(p, np.array(manual), rtol=0, atol=1e-10)


def test_a_blow_up_is_marked_not_raised() -> None:
    # x' = x^2 reaches infinity at t = 1 / x0: from x0 = 2, at 0.5 s.
    square = FunctionSystem(
        lambda x: x**2, lambda x: torch.zeros_like(x), dim=1, box=([0.1], [0.5])
    )
    train = simulate_dataset(square, trajectories=3, duration=0.5, rate=200.0, seed=0)
    peer = SINDYc(grid=[{"degree": 2, "fourier": 0, "threshold": 0.01}]).fit(train)
    far = np.full((2, 201, 1), 2.0)
    test = Dataset(far, np.zeros((2, 201)), train.dt)
    prediction = peer.predict(test)
    assert prediction.blown_up.all()
    first_nan = np.isnan(prediction.x_hat[0][:, 0]).argmax()
    assert 0 < first_nan * train.dt <= 0.5 + 1e-9


def test_linearization_of_the_identified_model(fitted: SINDYc, data: Dataset) -> None:
    ident = AnalyticLinearization(fitted.identified_system())
    exact = AnalyticLinearization(POLY)
    x = torch.tensor(np.random.default_rng(3).uniform(-2, 2, size=(20, 2)))
    np.testing.assert_allclose(ident.phi(x).numpy(), exact.phi(x).numpy(), rtol=0, atol=5e-3)
    peer = SINDYcLinearization(identified=fitted).fit(data)
    assert peer.hyperparameters == EXACT and peer.fit_seconds == fitted.fit_seconds
    short = Dataset(data.x[:2, :101], data.u[:2, :101], data.dt, metadata=data.metadata)
    with_truth = peer.predict(short, POLY)
    recorded = peer.predict(short)
    reference = evaluate_analytic(short, POLY, model_system=POLY, horizons=[0.1])
    assert reference.stats.mean_abs_error.max() < 1e-6  # the exact model: no error
    for prediction in (with_truth, recorded):
        assert not prediction.blown_up.any()
        for p, t in zip(prediction.x_hat, short, strict=True):
            np.testing.assert_allclose(p, t.x, rtol=0, atol=2e-3)
