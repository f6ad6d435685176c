"""The peers study: DMDc's errors agree with flinn.evaluation's and with a numpy rollout of
the least-squares model; a peer without its extra is recorded as skipped; the test set never
chooses a hyper-parameter."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

from flinn.data import Dataset
from flinn.evaluation import plots
from flinn.evaluation.metrics import error_at_horizons, error_curve
from flinn.evaluation.peers import DMDc, evaluate_peer
from flinn.evaluation.plots import save_figure
from flinn.studies import Budget, StudyContext
from flinn.studies.peers import peers_study
from flinn.systems import get_system

torch.set_num_threads(1)

HORIZONS = [0.1, 0.2]
TINY = Budget("tiny", {"c1": 0.0}, 0.0, "tiny", train_trajectories=5, duration=0.2)


@pytest.fixture(scope="module")
def c1_tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[StudyContext, Dataset, Dataset]:
    ctx = StudyContext(
        get_system("c1"), TINY, tmp_path_factory.mktemp("peers"), lambda _: None, "cpu"
    )
    return ctx, ctx.simulate(5, seed=0), ctx.simulate(3, seed=1000)


def _numpy_dmdc_errors(train: Dataset, test: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """[A B c] by least squares on every one-step pair, rolled out open loop in numpy."""
    x = np.concatenate([t.x[:-1] for t in train])
    u = np.concatenate([t.u[:-1] for t in train])
    x_next = np.concatenate([t.x[1:] for t in train])
    coef, *_ = np.linalg.lstsq(np.column_stack([x, u, np.ones(len(u))]), x_next, rcond=None)
    x_hat = np.empty_like(test.x)
    x_hat[:, 0] = test.x[:, 0]
    for k in range(test.x.shape[1] - 1):
        regressors = np.column_stack([x_hat[:, k], test.u[:, k], np.ones(len(test.u))])
        x_hat[:, k + 1] = regressors @ coef
    idx = [round(h / test.dt) for h in HORIZONS]
    err = np.abs(x_hat[:, idx] - test.x[:, idx])
    return err.mean(axis=0), err.std(axis=0)


def test_dmdc_errors_agree_with_flinn_evaluation_and_numpy(c1_tiny) -> None:  # noqa: ANN001
    ctx, train, test = c1_tiny
    block = peers_study(ctx, train, test, HORIZONS, names=["dmdc"])
    dmdc = block["models"]["dmdc"]
    assert dmdc["skipped"] is None and dmdc["trajectories"] == 3
    assert dmdc["blown_up_fraction"] == 0.0 and dmdc["fit_seconds"] >= 0
    assert block["training_trajectories"] == 5 and block["test_trajectories"] == 3
    # DMDc has no hyper-parameters: the study's fit is the least-squares fit on all of train.
    reference = evaluate_peer(DMDc().fit(train), test, HORIZONS).stats
    np.testing.assert_allclose(dmdc["mean_abs_error"], reference.mean_abs_error, rtol=1e-9)
    np.testing.assert_allclose(dmdc["std_abs_error"], reference.std_abs_error, rtol=1e-9)
    # The same errors from the metric itself, on DMDc's own predictions.
    x_hat = np.stack(DMDc().fit(train).predict(test).x_hat)
    direct = error_at_horizons(x_hat, test.x, test.dt, HORIZONS)
    np.testing.assert_allclose(dmdc["mean_abs_error"], direct.mean_abs_error, rtol=1e-9)
    # And from a rollout written here, independent of flinn's rollout code.
    mean, std = _numpy_dmdc_errors(train, test)
    np.testing.assert_allclose(dmdc["mean_abs_error"], mean, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(dmdc["std_abs_error"], std, rtol=1e-8, atol=1e-12)


def test_a_peer_without_its_extra_is_skipped_with_the_reason(
    c1_tiny,  # noqa: ANN001
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    ctx, train, test = c1_tiny
    monkeypatch.setitem(sys.modules, "pysindy", None)  # as if pysindy were not installed
    models = peers_study(ctx, train, test, HORIZONS, names=["dmdc", "sindyc"])["models"]
    assert list(models) == ["dmdc", "sindyc"]
    assert models["sindyc"] == {"skipped": "SINDYc needs pysindy 2.x: pip install flinn[peers]"}
    assert np.array(models["dmdc"]["mean_abs_error"]).shape == (len(HORIZONS), 2)


def test_the_test_set_chooses_no_hyperparameter(c1_tiny) -> None:  # noqa: ANN001
    ctx, train, test = c1_tiny
    other = ctx.simulate(3, seed=2000)
    grid = [{"dictionary": "poly", "degree": d, "ridge": 0.0} for d in (1, 2)]
    runs = [
        peers_study(ctx, train, t, HORIZONS, names=["edmdc"], options={"edmdc": {"grid": grid}})
        for t in (test, other)
    ]
    first, second = (r["models"]["edmdc"] for r in runs)
    assert first["hyperparameters"] == second["hyperparameters"]
    assert first["mean_abs_error"] != second["mean_abs_error"]


def test_the_peers_figure_draws_every_method_in_its_own_colour(
    c1_tiny,  # noqa: ANN001
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    ctx, train, test = c1_tiny
    ctx.curves.update(
        learned=error_curve(test.x + 0.01, test.x, test.dt),
        analytic=error_curve(test.x + 0.02, test.x, test.dt),
    )
    drawn = []

    def keep(fig, path):  # noqa: ANN001, ANN202
        drawn.append(fig)
        return save_figure(fig, path)

    monkeypatch.setattr(plots, "save_figure", keep)
    grid = [{"dictionary": "poly", "degree": 1, "ridge": 0.0}]
    peers_study(ctx, train, test, HORIZONS, ["dmdc", "edmdc"], {"edmdc": {"grid": grid}})
    assert (ctx.out / ctx.figures["peers"]).is_file()
    (figure,) = drawn
    for ax in figure.axes[:2]:  # one panel per state
        lines = ax.get_lines()
        assert [line.get_label() for line in lines] == [
            "learned (mean)",
            "analytic (mean)",
            "dmdc (mean)",
            "edmdc (mean)",
        ]
        colours = [line.get_color() for line in lines]
        assert colours[:2] == ["tab:green", "tab:red"] and len(set(colours)) == 4
        assert not ax.collections  # means only: no std bands
