"""The constrained-control comparison: its parsing, its figures and the CLI's refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from flinn import cli
from flinn.data import Dataset
from flinn.errors import ControlError
from flinn.evaluation.closed_loop import ClosedLoopResult
from flinn.evaluation.mpc_comparison import (
    ComparisonConfig,
    _realized_cost,
    compare_mpc,
    parse_x_limits,
)
from flinn.evaluation.peers import make_peer
from flinn.models import FLNet, ModelConfig
from flinn.systems import C1
from flinn.training.checkpoint import save_checkpoint

pytest.importorskip("daqp")
torch.set_num_threads(1)


def c1_model() -> FLNet:
    """An untrained float64 C1-shaped model with its normalisers fitted on the C1 box."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    model = FLNet(
        2,
        1e-3,
        ModelConfig(dtype="float64", alpha_hidden=(8,), beta_hidden=(8,), coupling_hidden=(8,)),
    )
    x = 20 * torch.rand(300, 2, generator=gen, dtype=torch.float64) - 10
    u = 6 * torch.rand(300, generator=gen, dtype=torch.float64) - 3
    return model.from_data_statistics(x, u)


def c1_edmdc() -> object:
    """flinn's EDMDc peer (quadratic dictionary) on 20 short Euler runs of C1 at 1 ms."""
    rng = np.random.default_rng(0)
    system = C1()
    xs, us = [], []
    for _ in range(20):
        x, u = [rng.uniform(-3, 3, 2)], rng.uniform(-3, 3, 20)
        for uk in u[:-1]:
            x.append(x[-1] + 1e-3 * np.array(system.scalar_dynamics(tuple(x[-1]), float(uk))))
        xs.append(np.array(x))
        us.append(u)
    grid = [{"dictionary": "poly", "degree": 2, "ridge": 1e-6}]
    return make_peer("edmdc-lifted", grid=grid).fit(Dataset(np.stack(xs), np.stack(us), 1e-3))


def test_x_limits_by_name_or_number() -> None:
    assert parse_x_limits([["x2", "3"], ["1", "-1", "2"]], C1()) == {1: 3.0, 0: (-1.0, 2.0)}
    assert parse_x_limits(None, C1()) is None
    with pytest.raises(ControlError, match="unknown state 'x9'"):
        parse_x_limits([["x9", "1"]], C1())
    with pytest.raises(ControlError, match="give L"):
        parse_x_limits([["x1", "1", "2", "3"]], C1())


def test_realized_cost_is_the_stage_cost_summed_over_the_run() -> None:
    x = np.array([[[1.0, 2.0], [0.5, -1.0], [0.0, 0.0]]])
    u = np.array([[3.0, -1.0, np.nan]])
    result = ClosedLoopResult(times=np.array([0.0, 0.1, 0.2]), x=x, u=u)
    q = np.diag([2.0, 1.0])
    expected = ((2 * 1 + 4 + 0.5 * 9) + (2 * 0.25 + 1 + 0.5 * 1)) * 0.1
    assert _realized_cost(result, q, 0.5, np.zeros(2), 0.0)[0] == pytest.approx(expected, abs=1e-12)


def test_the_comparison_reports_every_controller_within_the_limits() -> None:
    cfg = ComparisonConfig(
        Q=np.diag([10.0, 1.0]),
        R=0.1,
        u_limit=2.0,
        horizon_s=0.04,
        x_limits={1: 20.0},
        duration=0.02,
        starts=2,
        nonlinear=False,
    )
    comparison = compare_mpc(c1_model(), C1(), cfg, koopman=c1_edmdc())
    assert set(comparison.reports) == {"mpc", "linear", "koopman"}
    for report in comparison.reports.values():
        assert report.cost.shape == (2,) and (report.cost > 0).all()
        assert (report.u_violation == 0).all() and set(report.x_violation) == {1}
    for name in ("mpc", "koopman"):  # a solve every 2 ms over 21 samples, for 2 loops
        assert comparison.reports[name].solve_ms.size == 2 * 11
        assert comparison.reports[name].fallbacks == 0
    summary = comparison.to_dict()["mpc"]
    assert summary["x_at_limit_starts"] == {"1": 0}  # |x2| <= 20 is far from these runs
    # Both clocks are recorded; their order is not asserted: CPU and wall time come from
    # different clocks, and on a busy machine a median may tie either way (a timed check).
    assert 0 < summary["solve_cpu_ms_median"] < float("inf")
    assert 0 < summary["solve_ms_median"] < float("inf")


@pytest.fixture
def checkpoint(tmp_path: Path) -> Path:
    return save_checkpoint(tmp_path / "c1.safetensors", c1_model())


def test_control_mpc_refuses_in_one_line(
    checkpoint: Path, capsys: pytest.CaptureFixture[str]
) -> None:  # noqa: E501
    base = ["control", "--model", str(checkpoint), "--system", "c1"]
    assert cli.main([*base, "--mpc", "1"]) == 2
    err = capsys.readouterr().err
    assert "--mpc HORIZON needs --lqr" in err and err.count("\n") == 1
    full = [*base, "--mpc", "1", "--lqr", "10", "1", "0.1", "--u-limit", "2"]
    assert cli.main([*full, "--x-limit", "x7", "1"]) == 2
    err = capsys.readouterr().err
    assert "unknown state 'x7'" in err and err.count("\n") == 1


def test_mpc_hold_reaches_the_learned_mpc(
    checkpoint: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from flinn.evaluation import mpc_comparison

    seen = {}

    def stop(model: object, system: object, config: ComparisonConfig, **kwargs: object) -> None:
        seen["hold"], seen["input_model"] = config.mpc_hold, config.mpc_input_model
        raise ControlError("stopped here")

    monkeypatch.setattr(mpc_comparison, "compare_mpc", stop)
    base = ["control", "--model", str(checkpoint), "--system", "c1", "--no-koopman", "--mpc"]
    full = [*base, "1", "--lqr", "10", "1", "0.1", "--u-limit", "2"]
    for extra, hold in (([], "v"), (["--mpc-hold", "u"], "u")):  # v the default
        assert cli.main([*full, *extra]) == 2
        assert seen["hold"] == hold and "stopped here" in capsys.readouterr().err
    for extra, kind in (([], "tangent"), (["--mpc-input-model", "frozen"], "frozen")):
        assert cli.main([*full, *extra]) == 2
        assert seen["input_model"] == kind and "stopped here" in capsys.readouterr().err


class BlackBoxC1:
    """C1 as a plant flinn does not know: the same simulator, its model hidden."""

    def __init__(self, dt: float) -> None:
        from flinn.plants import SystemPlant

        self._inner = SystemPlant(C1(), dt)
        self.name, self.dt = "black-box-c1", dt
        self.state_names, self.state_box = self._inner.state_names, self._inner.state_box
        self.input_range = self._inner.input_range

    def reset(self, x0: np.ndarray) -> np.ndarray:
        return self._inner.reset(x0)

    def step(self, u: np.ndarray) -> np.ndarray:
        return self._inner.step(u)


def test_on_a_plant_without_a_model_it_runs_the_same_loops_without_the_nonlinear_mpc() -> None:
    cfg = ComparisonConfig(
        Q=np.diag([10.0, 1.0]), R=0.1, u_limit=2.0, horizon_s=0.04, duration=0.02, starts=2
    )
    model = c1_model()
    known = compare_mpc(model, C1(), cfg)
    blind = compare_mpc(model, BlackBoxC1(model.dt), cfg)
    assert set(known.reports) == {"mpc", "linear", "nmpc"}
    assert set(blind.reports) == {"mpc", "linear"}  # no model: no nonlinear MPC anchor
    assert np.array_equal(blind.x0, known.x0)  # the plant's box is C1's
    for name in ("mpc", "linear"):  # the same loops on the same simulator
        assert np.allclose(blind.results[name].x, known.results[name].x, rtol=0, atol=1e-12)
    (note,) = blind.notes
    assert "no known model, so no nonlinear MPC" in note
    # The cost weighs u against the learned model's steady input, named in the note.
    mpc = blind.reports["mpc"]
    u_eq = float(note.rsplit("u_eq = ", 1)[1])
    expected = _realized_cost(blind.results["mpc"], cfg.Q, 0.1, np.zeros(2), u_eq)
    assert np.allclose(mpc.cost, expected, rtol=1e-5)
    assert not known.notes
