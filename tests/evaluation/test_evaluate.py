"""evaluate_model: learned and analytic errors on the same trajectories, dense or ragged."""

from __future__ import annotations

import numpy as np
import torch

from flinn.data import Dataset
from flinn.evaluation.evaluate import evaluate_model
from flinn.evaluation.prediction import predict_dataset
from flinn.generation import simulate_dataset
from flinn.models import FLNet
from flinn.systems import C1

torch.set_num_threads(1)


def _ragged(dense: Dataset, cut: int) -> Dataset:
    """The same trajectories, the last one ``cut`` samples shorter, the metadata kept."""
    xs = [t.x for t in dense]
    us = [t.u for t in dense]
    xs[-1], us[-1] = xs[-1][:-cut], us[-1][:-cut]
    return Dataset(xs, us, dense.dt, dense.system, dense.state_names, metadata=dense.metadata)


def test_ragged_data_keeps_the_exact_input_for_the_baseline() -> None:
    dense = simulate_dataset(C1(), trajectories=3, duration=0.2, rate=1000.0, seed=4)
    ragged = _ragged(dense, cut=50)
    model = FLNet(2, dense.dt).double()
    on_dense = evaluate_model(model, dense, C1(), horizons=[0.1])
    on_ragged = evaluate_model(model, ragged, C1(), horizons=[0.1])
    # Before the fix the ragged set lost its metadata, so the baseline interpolated samples.
    assert on_dense.analytic.input_source == "excitation"
    assert on_ragged.analytic.input_source == "excitation"
    np.testing.assert_allclose(
        on_ragged.analytic.stats.mean_abs_error,
        on_dense.analytic.stats.mean_abs_error,
        rtol=1e-9,
        atol=1e-12,
    )


def test_predictions_of_ragged_data_match_the_dense_ones() -> None:
    dense = simulate_dataset(C1(), trajectories=3, duration=0.1, rate=1000.0, seed=5)
    ragged = _ragged(dense, cut=20)
    model = FLNet(2, dense.dt).double()
    full, part = predict_dataset(model, dense), predict_dataset(model, ragged)
    assert [len(p) for p in part] == [101, 101, 81]
    for a, b in zip(full, part, strict=True):
        np.testing.assert_allclose(b, a[: len(b)], rtol=0, atol=1e-10)


def test_peers_are_measured_on_the_same_trajectories_and_horizons() -> None:
    train = simulate_dataset(C1(), trajectories=4, duration=0.2, rate=200.0, seed=0)
    test = simulate_dataset(C1(), trajectories=3, duration=0.2, rate=200.0, seed=1000)
    model = FLNet(2, test.dt).double()
    plain = evaluate_model(model, test, horizons=[0.1, 0.2])
    assert plain.peers == {} and "peers" not in plain.to_json()
    ev = evaluate_model(model, test, horizons=[0.1, 0.2], peers=["dmdc"], train=train)
    out = ev.to_json()
    assert out["peers"] == ["dmdc"]
    assert set(out["learned"]) <= set(out["dmdc"])
    assert ev.peers["dmdc"].stats.horizons == ev.learned.horizons
    assert ev.peers["dmdc"].stats.count == ev.learned.count == 3
    # The learned block is unchanged by asking for peers.
    np.testing.assert_array_equal(ev.learned.mean_abs_error, plain.learned.mean_abs_error)


def test_given_horizons_are_checked_first_and_kept_once() -> None:
    import pytest

    from flinn.errors import DataError
    from flinn.evaluation.evaluate import horizons_within

    data = Dataset(np.zeros((2, 11, 2)), np.zeros((2, 11)), 0.01)  # 0.1 s long
    assert horizons_within(data, [0.05, 0.1, 0.05]) == [0.05, 0.1]
    with pytest.raises(DataError, match="beyond the data, which is 0.1 s long"):
        horizons_within(data, [0.05, 5.0])
    with pytest.raises(DataError, match="not a multiple of the sampling period"):
        horizons_within(data, [0.015])
