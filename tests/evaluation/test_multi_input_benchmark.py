"""The closed loop and the benchmark for m >= 2 inputs: a tiny trained mixed-chains model,
the analytic controllers, identification logs, and the control / collect commands."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from flinn.cli import main
from flinn.data import Dataset
from flinn.evaluation.closed_loop import simulate_closed_loop
from flinn.evaluation.control_benchmark import BenchmarkConfig, run_control_benchmark
from flinn.evaluation.control_plots import plot_benchmark
from flinn.evaluation.control_targets import (
    SineReference,
    equilibrium_at_outputs,
    reference_states_multi,
)
from flinn.evaluation.identification import identification_data
from flinn.feedback import MultiLinearizingController, poles_from_continuous
from flinn.generation import simulate_dataset
from flinn.models import ModelConfig
from flinn.systems.multi_input import MixedChains, TwoLinkArm
from flinn.training import TrainConfig, train

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny_mixed(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    data = simulate_dataset(MixedChains(), trajectories=12, duration=0.5, seed=0)
    folder = tmp_path_factory.mktemp("tiny-mixed") / "run"
    config = TrainConfig(
        epochs=6,
        steps_per_epoch=20,
        batch_size=64,
        window=50,
        curriculum=(10, 25),
        curriculum_epochs=2,
        model=ModelConfig(alpha_hidden=(16,), beta_hidden=(16,), coupling_hidden=(16,)),
    )
    model = train(data, config, folder, progress=False, log=lambda _: None).model
    model.eval()
    return model, folder


def test_equilibrium_at_outputs_closed_form() -> None:
    x, u = equilibrium_at_outputs(TwoLinkArm(), (-1.2, 0.5))
    assert np.allclose(x, [-1.2, 0.5, 0.0, 0.0], rtol=0, atol=1e-12)
    # At rest the torques balance gravity alone.
    gravity = TwoLinkArm().bias_torques(torch.as_tensor(x)[None])[0].numpy()
    assert np.allclose(u, gravity, rtol=0, atol=1e-9)


def test_reference_states_multi_follow_the_first_output() -> None:
    system = MixedChains()
    x_eq, _ = equilibrium_at_outputs(system, (1.0, 0.5))
    ref = SineReference(offset=1.0, amplitude=0.3, omega=2.0)
    t = np.linspace(0.0, 2.0, 21)
    x = reference_states_multi(system, ref, t, x_eq)
    r = ref.derivatives(t, 1)
    assert np.allclose(x[:, 0], r[:, 0], rtol=0, atol=1e-9)
    assert np.allclose(x[:, 2], 0.5, rtol=0, atol=1e-9)  # the other output holds
    f = system.f(torch.as_tensor(x)).numpy()
    assert np.allclose(f[:, 0], r[:, 1], rtol=0, atol=1e-8)  # x1' = r' (G has no x1 row)


def test_tiny_trained_mixed_loop_ends_nearer_its_target(tiny_mixed) -> None:  # noqa: ANN001
    model, _ = tiny_mixed
    system = MixedChains()
    x_eq, _ = equilibrium_at_outputs(system, (1.0, 0.5))
    poles = poles_from_continuous([-3.0, -4.0, -3.0], model.dt)
    ctrl = model.controller(poles=poles, x_eq=x_eq)
    assert isinstance(ctrl, MultiLinearizingController)
    assert ctrl.outputs == (0, 2) and ctrl.K.shape == (2, 3) and ctrl.K_i.shape == (2, 2)
    lo, hi = ctrl.u_bounds
    assert lo.shape == (2,) and np.isfinite(lo).all() and np.isfinite(hi).all()
    x0 = np.array([[2.5, 1.0, 1.2], [-0.5, -1.0, -0.5], [1.0, 3.0, 1.5]])
    res = simulate_closed_loop(system, ctrl, x0, 1.5, substeps=2)
    assert res.u.shape == (3, res.times.size, 2) and res.saturated.shape == res.u.shape
    start = np.abs(x0 - x_eq).max(axis=1)
    end = np.abs(res.x[:, -1] - x_eq).max(axis=1)
    assert (end < start).all(), (start, end)
    assert (res.u[:, :-1] >= lo).all() and (res.u[:, :-1] <= hi).all()


def test_benchmark_json_and_plot_for_two_inputs(tiny_mixed) -> None:  # noqa: ANN001
    model, _ = tiny_mixed
    config = BenchmarkConfig(starts=2, duration=0.2)
    bench = run_control_benchmark(model, MixedChains(), config)
    out = json.loads(json.dumps(bench.to_dict()))
    assert set(out["scenarios"]) == {"origin", "equilibrium", "tracking"}
    assert np.allclose(out["scenarios"]["equilibrium"]["x_target"][0], 2.0, atol=1e-12)
    for entry in out["scenarios"].values():
        assert {"learned", "analytic_exact", "analytic_wrong"} <= set(entry)
        peaks = entry["learned"]["peak_u_max_per_input"]
        assert len(peaks) == 2 and max(peaks) == entry["learned"]["peak_u_max"]
    assert len(out["u_bounds"]) == 2 and len(out["u_bounds"][0]) == 2
    assert out["designs"]["origin/learned"]["outputs"] == [0, 2]
    fig = plot_benchmark(bench, "tracking", MixedChains.state_names)
    assert len(fig.axes) == 5  # three states, two inputs


def test_benchmark_of_the_analytic_controllers_alone() -> None:
    config = BenchmarkConfig(starts=2, duration=0.1, tracking=False, u_limit=30.0)
    bench = run_control_benchmark(None, TwoLinkArm(), config)
    assert bench.dt == pytest.approx(0.005, abs=1e-15)
    scenario = bench.scenarios[0]
    assert set(scenario.runs) == {"analytic_exact", "analytic_wrong"}
    assert np.abs(scenario.runs["analytic_exact"].u).max() <= 30.0


def test_identification_logs_have_two_inputs(tiny_mixed) -> None:  # noqa: ANN001
    model, _ = tiny_mixed
    data = identification_data(model, MixedChains(), [1.0], runs=2, duration=0.2, seed=1)
    assert data.m == 2 and data.num_trajectories == 2
    assert np.stack([t.u for t in data]).shape == (2, 41, 2)


def test_cli_control_and_collect_take_two_inputs(
    tiny_mixed,  # noqa: ANN001
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    _, folder = tiny_mixed
    out = tmp_path / "control.json"
    argv = ["control", "--model", str(folder), "--system", "mixed", "--duration", "0.1"]
    argv += ["--starts", "2", "--no-tracking", "--json", str(out), "--lqr", "1", "1", "1", "1"]
    assert main(argv) == 0
    assert "learned" in capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result["lqr"][1] == 1.0 and set(result["scenarios"]) == {"origin", "equilibrium"}
    logs = tmp_path / "logs.npz"
    argv = ["collect", "--model", str(folder), "--system", "mixed", "--out", str(logs)]
    assert main([*argv, "--targets", "1.0", "--runs", "2", "--duration", "0.1"]) == 0
    assert Dataset.load(logs).m == 2
    capsys.readouterr()
    # A model and a plant with different input counts: one line.
    assert main(["control", "--model", str(folder), "--system", "c1", "--starts", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["flinn: error: the model has 2 inputs but c1 has 1"]
    assert math.isfinite(result["scenarios"]["origin"]["learned"]["peak_u_max"])
