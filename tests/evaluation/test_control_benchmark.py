"""The closed-loop benchmark: equilibria, references, metrics, a tiny trained C1 model, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from flinn.cli import main
from flinn.evaluation.closed_loop import ClosedLoopResult, simulate_closed_loop
from flinn.evaluation.control_benchmark import (
    BenchmarkConfig,
    _flagged,
    loop_metrics,
    run_control_benchmark,
)
from flinn.evaluation.control_plots import plot_benchmark
from flinn.evaluation.control_targets import SineReference, equilibrium_at, reference_states
from flinn.feedback import poles_from_continuous
from flinn.generation import simulate_dataset
from flinn.systems import C1, C3
from flinn.training import TrainConfig, train

torch.set_num_threads(1)


def test_equilibrium_at_closed_forms() -> None:
    x, u = equilibrium_at(C1(), 2.0)
    # x1' = x2 - 0.25 x1^3 - 0.01 x1 = 0, x2' = u - 0.25 x1 sin(x2) = 0.
    assert np.allclose(x, [2.0, 2.02], rtol=0, atol=1e-12)
    assert math.isclose(u, 0.5 * math.sin(2.02), rel_tol=0, abs_tol=1e-12)
    # C3 at rest: gravity balanced by the spring, the motor torque by spring and the
    # friction at zero speed (the Stribeck term, f_s - f_v = 0.7).
    x, u = equilibrium_at(C3(), 0.2)
    assert x[1] == 0.0 and x[3] == 0.0
    assert math.isclose(u, 0.7 + 9.8 * math.sin(0.2), rel_tol=0, abs_tol=1e-9)


def test_reference_states_have_the_reference_output() -> None:
    ref = SineReference(offset=1.0, amplitude=0.5, omega=2.0)
    t = np.linspace(0.0, 3.0, 31)
    x = reference_states(C1(), ref, t)
    r = ref.derivatives(t, 1)
    assert np.allclose(x[:, 0], r[:, 0], rtol=0, atol=1e-9)
    # x1' along the reference is r'.
    f1 = C1().f(torch.as_tensor(x))[:, 0].numpy()
    assert np.allclose(f1, r[:, 1], rtol=0, atol=1e-8)


def test_loop_metrics_hand_made() -> None:
    times = np.arange(5) * 0.5
    x = np.array([[[2.0, 0.0], [1.0, 0.0], [0.05, 0.0], [0.01, 0.0], [0.01, 0.0]]])
    u = np.array([[-3.0, 1.0, 0.5, 0.0, 0.0]])
    res = ClosedLoopResult(times, x, u)
    m = loop_metrics(res, np.zeros(2), width=np.array([10.0, 10.0]), radius=0.01)
    # Box-width distances 0.2, 0.1, 0.005, 0.001, 0.001: inside 0.01 from t = 1 s.
    assert m.settling_time[0] == 1.0 and m.settled_fraction == 1.0
    assert math.isclose(m.offset[0], 0.001, rel_tol=1e-12)
    assert math.isclose(m.ise[0], (0.04 + 0.01 + 0.005**2 + 0.001**2) * 0.5, rel_tol=1e-12)
    assert math.isclose(m.ise_output[0], (0.04 + 0.01 + 0.005**2 + 0.001**2) * 0.5, rel_tol=1e-12)
    assert m.peak_u[0] == 3.0


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    data = simulate_dataset(C1(), trajectories=12, duration=0.5, seed=0)
    folder = tmp_path_factory.mktemp("tiny") / "run"
    config = TrainConfig(
        epochs=6,
        steps_per_epoch=20,
        batch_size=64,
        window=50,
        curriculum=(10, 25),
        curriculum_epochs=2,
    )
    model = train(data, config, folder, progress=False, log=lambda _: None).model
    model.eval()
    return model, folder


def test_tiny_trained_c1_loop_ends_nearer_its_target(tiny_run) -> None:  # noqa: ANN001
    model, _ = tiny_run
    x_eq, _ = equilibrium_at(C1(), 1.0)
    ctrl = model.controller(poles=poles_from_continuous([-3.0, -4.0], model.dt), x_eq=x_eq)
    # The model stored its training domain; the input is saturated to it.
    assert np.isfinite(ctrl.u_bounds).all()
    x0 = np.array([[3.0, 2.0], [-2.0, -3.0], [0.0, 4.0]])
    res = simulate_closed_loop(C1(), ctrl, x0, 1.0, substeps=2)
    start = np.abs(x0 - x_eq).max(axis=1)
    end = np.abs(res.x[:, -1] - x_eq).max(axis=1)
    assert (end < start).all()
    assert (res.u[:, :-1] >= ctrl.u_bounds[0]).all() and (res.u[:, :-1] <= ctrl.u_bounds[1]).all()
    assert res.out_of_domain is not None and res.out_of_domain.shape == res.u.shape


def test_benchmark_json_and_plot(tiny_run) -> None:  # noqa: ANN001
    model, _ = tiny_run
    bench = run_control_benchmark(
        model, C1(), BenchmarkConfig(starts=2, duration=0.2, x_eq=(1.0, 0.26))
    )
    out = json.loads(json.dumps(bench.to_dict()))
    assert set(out["scenarios"]) == {"origin", "equilibrium", "tracking"}
    for entry in out["scenarios"].values():
        assert {"learned", "analytic_exact", "analytic_wrong"} <= set(entry)
    assert "rms_tracking_median" in out["scenarios"]["tracking"]["learned"]
    assert out["poles_continuous"] == [[-3.0, 0.0], [-4.0, 0.0]]
    # The exact law (no integrator) has its designed poles on the plant; the learned law's
    # loop is recorded with its integrator's pole.
    exact = np.array(out["designs"]["origin/analytic_exact"]["poles_on_plant"])
    np.testing.assert_allclose(exact, [[-4.0, 0.0], [-3.0, 0.0]], atol=0.01)
    assert len(out["designs"]["equilibrium/learned"]["poles_on_plant"]) == 3
    fig = plot_benchmark(bench, "tracking", C1.state_names)
    assert len(fig.axes) == 3


def test_a_benchmark_takes_the_analytic_loops_of_another_with_the_same_settings(
    tiny_run,  # noqa: ANN001
) -> None:
    model, _ = tiny_run
    config = BenchmarkConfig(starts=2, duration=0.1, x_eq=(1.0, 0.26))
    first = run_control_benchmark(model, C1(), config)
    said: list[str] = []
    again = run_control_benchmark(model, C1(), config, progress=said.append, reuse=first)
    assert again.to_dict() == first.to_dict()  # every number, the designs with them
    assert said == [f"c1 {label}: learned" for label in ("origin", "equilibrium", "tracking")]
    for old, new in zip(first.scenarios, again.scenarios, strict=True):
        assert new.runs["analytic_exact"] is old.runs["analytic_exact"]
        assert new.runs["learned"] is not old.runs["learned"]
    # Under another trust region only the flags change: set again from the states and the
    # clipped inputs (the saturation is the region's input range), they are the loop's own.
    for sc in first.scenarios:
        run = sc.runs["analytic_exact"]
        np.testing.assert_array_equal(_flagged(run, first.region).out_of_domain, run.out_of_domain)
    # Another saturation (or start, design...): the analytic loops run again.
    clipped = BenchmarkConfig(starts=2, duration=0.1, x_eq=(1.0, 0.26), u_limit=1.0)
    said.clear()
    other = run_control_benchmark(model, C1(), clipped, progress=said.append, reuse=first)
    assert len(said) == 9 and other.settings != first.settings
    # A wrong model of the caller's is never taken for the default one.
    said.clear()
    run_control_benchmark(model, C1(), config, C1().uncertain(), said.append, reuse=first)
    assert len(said) == 9


def test_cli_control(tiny_run, tmp_path, capsys) -> None:  # noqa: ANN001
    _, folder = tiny_run
    out = tmp_path / "control.json"
    argv = ["control", "--model", str(folder), "--system", "c1", "--duration", "0.1"]
    argv += ["--starts", "2", "--no-tracking", "--json", str(out), "--plots", str(tmp_path)]
    assert main(argv) == 0
    result = json.loads(out.read_text())
    assert set(result["scenarios"]) == {"origin", "equilibrium"}
    assert (tmp_path / "origin.png").stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "learned" in printed
    # The data-only peer, fitted on the run's own training data, has its rows (or a note).
    assert printed.count("  sindyc-fl ") == 2 or "note: sindyc-fl skipped: " in printed
    assert "sindyc-fl" in result["scenarios"]["origin"] or "peer_fits" not in result
    # Both ways: continuous (1/s) and the discrete exp(s dt) the law was placed with.
    dt = result["dt"]
    discrete = ", ".join(f"{np.exp(s * dt):.6g}" for s in (-12.0, -4.0, -3.0))
    both = f"designed -12, -4, -3 1/s (discrete {discrete} at dt = {dt:g} s); on the plant "
    assert printed.count(f"learned loop's poles: {both}") == 2
    assert main(argv[:5] + ["--lqr", "1", "2"]) == 2  # n + 1 = 3 numbers needed


def test_the_benchmark_saturates_to_the_control_models_training_range(tiny_run) -> None:  # noqa: ANN001
    # A run whose control model trained on other data than its predictor (C1's default run:
    # the paper's set against 300 short runs) saturates to the range of the model that
    # runs the law, as that model's own controller does.
    import copy

    model, _ = tiny_run
    predictor, control = copy.deepcopy(model), copy.deepcopy(model)
    with torch.no_grad():
        control.u_min.fill_(-7.0)
        control.u_max.fill_(6.0)
    predictor.use_control_model(control)
    bench = run_control_benchmark(
        predictor, C1(), BenchmarkConfig(starts=1, duration=0.05, tracking=False)
    )
    assert bench.u_bounds == (-7.0, 6.0) != (float(model.u_min), float(model.u_max))
    assert tuple(predictor.controller(poles_per_second=[-3.0, -4.0]).u_bounds) == (-7.0, 6.0)
