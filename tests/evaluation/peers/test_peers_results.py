"""Peers judged like flinn's model: blown-up trajectories, JSON blocks, missing extras, CLI."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from flinn.cli import main
from flinn.data import Dataset
from flinn.errors import ArgumentError
from flinn.evaluation.peers import (
    DMDc,
    MissingExtra,
    SINDYc,
    evaluate_peer,
    evaluate_peers,
    make_peer,
    peer_names,
)
from flinn.generation import simulate_dataset
from flinn.models import FLNet
from flinn.systems import C1
from flinn.training.checkpoint import save_checkpoint

torch.set_num_threads(1)


def _growth(x0: np.ndarray, samples: int) -> Dataset:
    """x[k+1] = 1.1 x[k]: from 1 it stays below 100 x 1.1^9 for 10 samples, not for 60."""
    x = x0[:, None, None] * 1.1 ** np.arange(samples)[None, :, None]
    return Dataset(x, np.zeros((len(x0), samples)), dt=0.1)


def test_blown_up_trajectories_are_counted_and_left_out_of_the_statistics() -> None:
    peer = DMDc().fit(_growth(np.array([1.0, -1.0]), 10))
    test = _growth(np.array([1.0, 1e-3, -1e-3, 2.0]), 61)
    ev = evaluate_peer(peer, test, horizons=[1.0, 6.0])
    # 1.1^60 = 304: trajectories from 1 and 2 leave the bound (100 x max |x| = 236).
    assert ev.blown_up_fraction == pytest.approx(0.5, abs=0)
    assert ev.stats.count == 2
    np.testing.assert_allclose(ev.stats.mean_abs_error, 0.0, atol=1e-9)
    block = ev.to_json()
    assert {"mean_abs_error", "std_abs_error", "blown_up_fraction", "fit_seconds"} <= set(block)
    json.dumps(block, allow_nan=False)  # finite: no astronomic or NaN mean


def test_all_blown_up_gives_null_statistics() -> None:
    peer = DMDc().fit(_growth(np.array([1.0, -1.0]), 10))
    ev = evaluate_peer(peer, _growth(np.array([5.0]), 61), horizons=[1.0])
    assert ev.blown_up_fraction == 1.0 and ev.stats is None
    block = ev.to_json()
    assert block["mean_abs_error"] is None and block["trajectories"] == 0
    json.dumps(block, allow_nan=False)


def test_registry_names_and_unknown_name() -> None:
    assert peer_names() == [
        "dmdc",
        "edmdc",
        "edmdc-lifted",
        "sindyc",
        "sindyc-discrete",
        "sindyc-fl",
    ]
    with pytest.raises(ArgumentError, match="unknown peer 'koopman'"):
        make_peer("koopman")


@pytest.fixture()
def no_pysindy(monkeypatch: pytest.MonkeyPatch) -> None:
    """As if pysindy were not installed: ``import pysindy`` raises ImportError."""
    monkeypatch.setitem(sys.modules, "pysindy", None)


@pytest.mark.usefixtures("no_pysindy")
def test_a_missing_extra_is_one_line_naming_it() -> None:
    data = _growth(np.array([1.0, -1.0]), 10)
    for name in ("sindyc", "sindyc-discrete", "sindyc-fl"):
        with pytest.raises(MissingExtra, match=r"pip install flinn\[peers\]") as info:
            make_peer(name).fit(data)
        assert "\n" not in str(info.value)


@pytest.fixture(scope="module")
def c1_small() -> tuple[Dataset, Dataset]:
    train = simulate_dataset(C1(), trajectories=4, duration=0.2, rate=200.0, seed=0)
    test = simulate_dataset(C1(), trajectories=3, duration=0.2, rate=200.0, seed=1000)
    return train, test


@pytest.mark.usefixtures("no_pysindy")
def test_evaluate_peers_skips_a_peer_without_its_extra(c1_small) -> None:  # noqa: ANN001
    train, test = c1_small
    skipped: list[tuple[str, str]] = []
    results = evaluate_peers(
        ["dmdc", "sindyc"],
        train,
        test,
        [0.1, 0.2],
        on_missing_extra=lambda name, msg: skipped.append((name, msg)),
    )
    assert list(results) == ["dmdc"]
    assert skipped == [("sindyc", "SINDYc needs pysindy 2.x: pip install flinn[peers]")]
    with pytest.raises(MissingExtra):
        evaluate_peers(["sindyc"], train, test, [0.1])


def test_evaluate_peers_reports_each_candidate_of_a_search(c1_small) -> None:  # noqa: ANN001
    train, test = c1_small
    lines: list[str] = []
    grid = make_peer("edmdc").candidates(train)
    evaluate_peers(["dmdc", "edmdc"], train, test, [0.1], log=lines.append)
    searched = [line for line in lines if line.startswith("edmdc: candidate ")]
    assert len(grid) > 1 and len(searched) == len(grid)
    assert searched[0].startswith(f"edmdc: candidate 1/{len(grid)} (")
    assert "validation error" in searched[0]
    assert not any(line.startswith("dmdc: candidate") for line in lines)  # one setting: no search
    final = next(i for i, line in enumerate(lines) if line.startswith("edmdc: final fit on "))
    predicting = lines.index(f"edmdc: predicting {test.num_trajectories} test trajectories")
    assert lines.index(searched[-1]) < final < predicting


def test_sindyc_fl_reuses_the_sindyc_fit(c1_small) -> None:  # noqa: ANN001
    pytest.importorskip("pysindy")
    train, test = c1_small
    grid = [{"degree": 3, "fourier": 0, "threshold": 0.1}]
    results = evaluate_peers(
        ["sindyc", "sindyc-fl"], train, test, [0.1], C1(), options={"sindyc": {"grid": grid}}
    )
    assert results["sindyc-fl"].hyperparameters == results["sindyc"].hyperparameters
    assert results["sindyc-fl"].fit_seconds == results["sindyc"].fit_seconds


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory: pytest.TempPathFactory, c1_small) -> dict[str, Path]:  # noqa: ANN001
    train, test = c1_small
    folder = tmp_path_factory.mktemp("peers")
    run = folder / "run"
    run.mkdir()
    model = FLNet(2, train.dt)
    save_checkpoint(run / "best.safetensors", model, info={"system": "c1"})
    train.save(run / "data.npz")
    test.save(folder / "test.npz")
    train.save(folder / "train.npz")
    bare = folder / "bare"
    bare.mkdir()
    save_checkpoint(bare / "best.safetensors", model, info={"system": "c1"})
    return {"run": run, "test": folder / "test.npz", "train": folder / "train.npz", "bare": bare}


def test_cli_adds_a_block_per_baseline(cli_files, tmp_path, capsys) -> None:  # noqa: ANN001
    out = tmp_path / "eval.json"
    argv = ["evaluate", "--model", str(cli_files["run"]), "--data", str(cli_files["test"])]
    assert main([*argv, "--baselines", "dmdc,edmdc", "--no-baseline", "--json", str(out)]) == 0
    printed = capsys.readouterr()
    assert "dmdc: fit" in printed.out and "edmdc: fit" in printed.out
    assert "edmdc: candidate 1/" in printed.err  # the search shows its progress
    result = json.loads(out.read_text())
    assert result["peers"] == ["dmdc", "edmdc"] and "analytic" not in result
    for name in ("dmdc", "edmdc"):
        block = result[name]
        assert set(result["learned"]) <= set(block)
        assert (
            np.array(block["mean_abs_error"]).shape
            == np.array(result["learned"]["mean_abs_error"]).shape
        )
        assert block["blown_up_fraction"] == 0.0 and block["fit_seconds"] >= 0


@pytest.mark.usefixtures("no_pysindy")
def test_cli_skips_a_baseline_without_its_extra(cli_files, tmp_path, capsys) -> None:  # noqa: ANN001
    out = tmp_path / "eval.json"
    argv = ["evaluate", "--model", str(cli_files["bare"]), "--data", str(cli_files["test"])]
    argv += ["--train-data", str(cli_files["train"]), "--baselines", "dmdc,sindyc"]
    assert main([*argv, "--no-baseline", "--json", str(out)]) == 0
    err = capsys.readouterr().err
    assert "skipping sindyc: SINDYc needs pysindy 2.x: pip install flinn[peers]" in err
    assert "sindyc" not in json.loads(out.read_text())


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--baselines", "dmdc,koopman"], "--baselines: unknown 'koopman'"),
        (["--baselines", ","], "--baselines: unknown empty list"),
        (["--baselines", "dmdc"], "the peers need training data: give --train-data"),
    ],
)
def test_cli_mistakes_are_one_line(cli_files, capsys, extra, message) -> None:  # noqa: ANN001
    argv = ["evaluate", "--model", str(cli_files["bare"]), "--data", str(cli_files["test"])]
    assert main([*argv, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_library_call_without_training_data_is_an_argument_error(c1_small) -> None:  # noqa: ANN001
    from flinn.evaluation.evaluate import evaluate_model

    _, test = c1_small
    with pytest.raises(ArgumentError, match="peers need training data"):
        evaluate_model(FLNet(2, test.dt).double(), test, peers=["dmdc"])


def test_sindyc_class_names_its_extra() -> None:
    assert SINDYc.extra == "peers" and DMDc.extra is None
