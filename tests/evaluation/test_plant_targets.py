"""What a plant flinn does not know regulates to: the learned model's steady states, round
targets on the output's own range, and no origin scenario where the origin is outside the
plant's box (two tanks, whose levels are never 0; a heater in degC; a two-pump cascade);
with them MPC's one-sided input limit, a data-only peer's law beside the learned one, and
the note for an ``--x-eq`` that is no steady state."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flinn.analytic import AnalyticLinearization
from flinn.errors import ControlError
from flinn.evaluation.control_benchmark import BenchmarkConfig, run_control_benchmark
from flinn.evaluation.control_model import model_round_targets
from flinn.evaluation.control_targets import equilibrium_at
from flinn.evaluation.identification import identification_data
from flinn.evaluation.mpc_comparison import ComparisonConfig, compare_mpc
from flinn.evaluation.plant_targets import model_equilibrium, plant_equilibrium
from flinn.models import FLNet, ModelConfig
from flinn.plants import as_plant
from flinn.plants.batch import LoopBatch
from flinn.systems import C1, FunctionSystem

DT = 0.05
LOW, HIGH = 0.2, 2.0


def _flows(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The outflows of the lower tank (x1 = h2) and the upper one (x2 = h1)."""
    root = torch.sqrt(x.clamp(min=1e-9))
    return 0.8 * root[:, 0], 0.8 * root[:, 1]


def _tanks_f(x: torch.Tensor) -> torch.Tensor:
    out2, out1 = _flows(x)
    return torch.stack([out1 - out2, -out1], dim=1)


def _tanks_g(x: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])], dim=1)


TANKS = FunctionSystem(_tanks_f, _tanks_g, dim=2, names=("h2", "h1"), box=((LOW,) * 2, (HIGH,) * 2))


class Tanks:
    """Two tanks as a plant without a model: the output h2 first, the pumped tank h1 second."""

    dt = DT
    state_names = ("h2", "h1")
    state_box = ([LOW, LOW], [HIGH, HIGH])
    input_range = ([0.0], [2.0])

    def reset(self, x0):  # noqa: ANN001, ANN201
        self.x = np.array(x0, dtype=float)
        return self.x.copy()

    def step(self, u):  # noqa: ANN001, ANN201
        q = float(np.clip(u[0], 0.0, 2.0))
        for _ in range(10):
            x = torch.as_tensor(self.x[None])
            dx = (_tanks_f(x) + _tanks_g(x) * q)[0].numpy()
            self.x = self.x + DT / 10 * dx
        return self.x.copy()


def _prior_model(system, seed: int = 0) -> FLNet:  # noqa: ANN001
    """A float64 model whose prior is ``system`` itself (untrained: its exact
    linearization), normalised on states drawn in the tanks' box."""
    gen = torch.Generator().manual_seed(seed)
    config = ModelConfig(
        prior="nominal:test", dtype="float64", coupling_hidden=(8,), alpha_hidden=(8,)
    )
    model = FLNet(system.n, DT, config, prior=AnalyticLinearization(system))
    x = LOW + (HIGH - LOW) * torch.rand(400, system.n, generator=gen, dtype=torch.float64)
    model.from_data_statistics(x, 2.0 * torch.rand(400, generator=gen, dtype=torch.float64))
    return model.eval()


def test_the_steady_state_of_an_exact_model_is_the_systems_equilibrium() -> None:
    model = _prior_model(C1())
    expected = equilibrium_at(C1(), 0.3)[0]
    got = model_equilibrium(model, [0.3], [0], np.array([0.3, 0.0]))
    assert got is not None
    np.testing.assert_allclose(got, expected, atol=1e-8)


def test_a_tank_plant_regulates_to_levels_the_model_holds_still() -> None:
    plant = as_plant(LoopBatch(Tanks), DT)
    model = _prior_model(TANKS)
    # From (1.2, LOW), the start clipped into the box, to the steady state h1 = h2.
    np.testing.assert_allclose(plant_equilibrium(plant, [1.2], [0], model), [1.2, 1.2], atol=1e-8)
    # Without a model: the output's value and 0 elsewhere, as before.
    np.testing.assert_array_equal(plant_equilibrium(plant, [1.2], [0]), [1.2, 0.0])


def test_round_targets_lie_on_the_outputs_own_range() -> None:
    model = _prior_model(TANKS)
    width = float(model.training_domain()[1][0] - model.training_domain()[0][0])
    targets = model_round_targets(model, None, as_plant(LoopBatch(Tanks), DT))
    centre = (LOW + HIGH) / 2
    expected = [centre + d * 0.1 * width for d in (0.0, 0.5, -0.5, 1.0, -1.0)]
    assert targets == pytest.approx(expected)
    assert all(LOW < t < HIGH for t in targets)
    # A range that holds 0 (a position) keeps the targets around 0.
    assert model_round_targets(model, None)[0] == 0.0


def test_the_benchmark_skips_an_origin_outside_the_box() -> None:
    model = _prior_model(TANKS)
    config = BenchmarkConfig(starts=2, duration=0.2, poles=(-1.0, -1.5), tracking=False)
    # No --x-eq: the model's steady state with its output (h2) mid-range, both at 1.1 m.
    result = run_control_benchmark(model, LoopBatch(Tanks), config)
    assert [s.name for s in result.scenarios] == ["equilibrium"]
    np.testing.assert_allclose(result.scenarios[0].x_target, [1.1, 1.1], atol=1e-8)
    assert any(note.startswith("no --x-eq: the equilibrium scenario") for note in result.notes)
    config = BenchmarkConfig(
        starts=2, duration=10.0, poles=(-1.0, -1.5), tracking=False, x_eq=(1.0, 1.0)
    )
    result = run_control_benchmark(model, LoopBatch(Tanks), config)
    assert [s.name for s in result.scenarios] == ["equilibrium"]
    assert any("origin lies outside" in note for note in result.notes)
    # The exact model's law holds both tanks at 1 m.
    assert result.scenarios[0].metrics["learned"].settled_fraction == 1.0


def test_mpc_on_a_plant_whose_box_excludes_the_origin_regulates_mid_range() -> None:
    config = ComparisonConfig(
        Q=np.eye(2), R=0.1, u_limit=(0.0, 2.0), nonlinear=False, starts=2, duration=0.2
    )
    result = compare_mpc(_prior_model(TANKS), LoopBatch(Tanks), config)
    assert any("mid-range, x = [1.1, 1.1]" in note for note in result.notes), result.notes


def test_mpc_keeps_a_one_sided_input_limit() -> None:
    # A pump's flow: 0 <= q <= 2, the steady input 0.8 sqrt(1.2) = 0.876 near the top of
    # what a symmetric limit of 1 would allow.
    config = ComparisonConfig(
        Q=np.eye(2), R=0.1, u_limit=(0.0, 2.0), x_eq=(1.2, 1.2), nonlinear=False, starts=3,
        duration=1.0,
    )  # fmt: skip
    result = compare_mpc(_prior_model(TANKS), LoopBatch(Tanks), config)
    for name in ("mpc", "linear"):
        u = result.results[name].u
        assert float(np.nanmin(u)) >= 0.0 and float(np.nanmax(u)) <= 2.0
        assert float(np.max(result.reports[name].u_violation)) == 0.0
    assert float(np.nanmax(result.results["mpc"].u)) > 1.0  # the limit is not +-1


class Heater:
    """One state, a tank's temperature in 20-120 degC, the heater's duty in 0-1."""

    dt = 0.1
    state_names = ("T",)
    state_box = ([20.0], [120.0])
    input_range = ([0.0], [1.0])

    def reset(self, x0):  # noqa: ANN001, ANN201
        self.x = np.array(x0, dtype=float)
        return self.x.copy()

    def step(self, u):  # noqa: ANN001, ANN201
        self.x = self.x + self.dt * (-0.2 * (self.x - 20.0) + 30.0 * float(u[0]))
        return self.x.copy()


def test_one_state_in_degrees_targets_the_middle_of_its_range() -> None:
    gen = torch.Generator().manual_seed(0)
    model = FLNet(1, 0.1, ModelConfig(coupling_hidden=(8,), alpha_hidden=(8,), beta_hidden=(8,)))
    x = 20.0 + 100.0 * torch.rand(200, 1, generator=gen)
    model.from_data_statistics(x, torch.rand(200, generator=gen))
    targets = model_round_targets(model.eval(), None, as_plant(LoopBatch(Heater), 0.1))
    assert targets[0] == pytest.approx(70.0) and all(20.0 < t < 120.0 for t in targets)
    config = BenchmarkConfig(starts=2, duration=0.2, poles=(-1.0,), tracking=False)
    result = run_control_benchmark(model, LoopBatch(Heater), config)
    assert result.scenarios[0].x_target.tolist() == [pytest.approx(70.0)]


def test_a_data_only_peers_law_runs_beside_the_learned_one_on_a_black_box() -> None:
    seen = []

    def peers(plant):  # noqa: ANN001, ANN202
        seen.append(plant)
        return {"peer": TANKS}  # a peer whose identified model is the plant's own

    config = BenchmarkConfig(
        starts=2, duration=10.0, poles=(-1.0, -1.5), tracking=False, x_eq=(1.0, 1.0)
    )
    result = run_control_benchmark(_prior_model(TANKS), LoopBatch(Tanks), config, peer_models=peers)
    assert len(seen) == 1 and seen[0].system is None
    metrics = result.scenarios[0].metrics
    assert set(metrics) == {"learned", "peer"} and result.peers == ("peer",)
    assert metrics["peer"].settled_fraction == 1.0 == metrics["learned"].settled_fraction


class Cascade:
    """Two pumps, four tanks: u1 fills h1 -> h2, u2 fills h3 -> h4, and h2 drains into h4."""

    dt = DT
    state_names = ("h1", "h2", "h3", "h4")
    state_box = ([LOW] * 4, [HIGH] * 4)
    input_range = ([0.0, 0.0], [2.0, 2.0])

    def reset(self, x0):  # noqa: ANN001, ANN201
        self.x = np.array(x0, dtype=float)
        return self.x.copy()

    def step(self, u):  # noqa: ANN001, ANN201
        r = 0.8 * np.sqrt(np.maximum(self.x, 0.0))
        q = np.clip(np.asarray(u, dtype=float), 0.0, 2.0)
        rates = [q[0] - r[0], r[0] - r[1], q[1] - r[2], r[2] + 0.5 * r[1] - r[3]]
        self.x = self.x + DT * np.array(rates)
        return self.x.copy()


def test_a_two_input_round_holds_the_other_output_inside_its_range() -> None:
    gen = torch.Generator().manual_seed(0)
    config = ModelConfig(inputs=2, outputs=(1, 3), coupling_hidden=(8,), alpha_hidden=(8,))
    model = FLNet(4, DT, config)
    x = LOW + (HIGH - LOW) * torch.rand(300, 4, generator=gen)
    model.from_data_statistics(x, 2.0 * torch.rand(300, 2, generator=gen))
    logs = identification_data(
        model.eval(), LoopBatch(Cascade), [1.0], runs=2, duration=0.1, start_fraction=0.01
    )
    # The first output at its target, the second (h4) in the middle of its range, not at 0.
    first = np.stack([t.x[0] for t in logs])
    np.testing.assert_allclose(first[:, 1], 1.0, atol=0.05)
    np.testing.assert_allclose(first[:, 3], (LOW + HIGH) / 2, atol=0.05)


def test_an_x_eq_that_is_no_steady_state_gets_the_one_the_model_holds() -> None:
    config = BenchmarkConfig(
        starts=2, duration=0.2, poles=(-1.0, -1.5), tracking=False, x_eq=(1.0, 0.5)
    )
    result = run_control_benchmark(_prior_model(TANKS), LoopBatch(Tanks), config)
    # Both tanks rest at the same level: with h2 = 1 the model (the plant's own) holds h1 = 1.
    wanted = "with h2 = 1 is x = (1 1), not --x-eq"
    assert any(wanted in note for note in result.notes), result.notes
    config = BenchmarkConfig(
        starts=2, duration=0.2, poles=(-1.0, -1.5), tracking=False, x_eq=(1.0, 1.0)
    )
    result = run_control_benchmark(_prior_model(TANKS), LoopBatch(Tanks), config)
    assert not any("steady state" in note for note in result.notes)


def test_flinn_export_says_when_x_eq_is_no_steady_state() -> None:
    from flinn.cli.export import _steady_state_notes
    from flinn.feedback import LinearizingController

    model = _prior_model(TANKS)
    design = {"poles_per_second": [-1.0, -1.5], "u_limit": (0.0, 2.0)}
    wrong = LinearizingController(model, x_eq=(1.0, 0.5), **design)
    (note,) = _steady_state_notes(model, wrong, {"state_names": ["h2", "h1"]})
    assert "with h2 = 1 is x = (1 1), not --x-eq" in note
    right = LinearizingController(model, x_eq=(1.0, 1.0), **design)
    assert _steady_state_notes(model, right, {}) == []


def test_no_default_set_point_without_a_steady_state_in_the_box(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import flinn.evaluation.plant_targets as targets

    plant, model = as_plant(LoopBatch(Tanks), DT), _prior_model(TANKS)
    np.testing.assert_allclose(targets.mid_range_target(model, plant), [1.1, 1.1], atol=1e-8)
    monkeypatch.setattr(targets, "model_equilibrium", lambda *a: np.array([1.1, 0.05]))
    with pytest.raises(ControlError, match="holds no state inside it with h2 = 1.1: give"):
        targets.mid_range_target(model, plant)
