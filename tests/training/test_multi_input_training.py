"""Training on multi-input data (issue 10): simulate, train, save and load, CLI end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from flinn import cli
from flinn.data import Dataset
from flinn.errors import ConfigError, DataError, FlinnError
from flinn.generation import simulate_dataset, simulate_experiment
from flinn.models import ModelConfig
from flinn.simulate import MultiInput
from flinn.systems import C1, get_system, system_names
from flinn.systems.multi_input import MixedChains, TwoLinkArm
from flinn.training import TrainConfig, load_run, train
from flinn.training.problem import prepare, validation_error, with_data_inputs
from flinn.training.windows import WindowSampler

TINY_MODEL = ModelConfig(
    alpha_hidden=(16,), beta_hidden=(16,), coupling_hidden=(16,), dtype="float64"
)
TINY = TrainConfig(
    epochs=4,
    steps_per_epoch=10,
    batch_size=32,
    window=10,
    curriculum=(5,),
    curriculum_epochs=1,
    model=TINY_MODEL,
)
TINY_TOML = """\
epochs = 1
steps_per_epoch = 3
batch_size = 16
window = 5
curriculum = [5]
curriculum_epochs = 1

[model]
alpha_hidden = [8]
beta_hidden = [8]
coupling_hidden = [8]
"""


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def mixed() -> Dataset:
    return simulate_dataset(MixedChains(), trajectories=8, duration=0.3, rate=200.0, seed=1)


def test_registry_lists_the_multi_input_systems() -> None:
    assert {"arm", "mixed"} <= set(system_names())
    assert isinstance(get_system("arm"), TwoLinkArm)
    assert isinstance(get_system("mixed"), MixedChains)
    # The name a dataset records finds the system too.
    assert isinstance(get_system("two-link-arm"), TwoLinkArm)
    assert isinstance(get_system("mixed-chains"), MixedChains)


def test_systems_command_shows_m_only_for_several_inputs(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cli.main(["systems"]) == 0
    lines = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()}
    assert " n=4 m=2  paper data: 200 x 2 s at 200 Hz" in lines["arm"]
    assert " n=3 m=2  paper data: 100 x 2 s at 200 Hz" in lines["mixed"]
    for name in ("c1", "c2", "c3"):
        assert "m=" not in lines[name]
    assert lines["c1"].startswith("c1     n=2  paper data: 30 x 2 s at 1000 Hz        Second")


def test_simulate_dataset_of_a_multi_input_system(mixed: Dataset) -> None:
    sim = simulate_experiment(MixedChains(), 8, 0.3, 200.0, seed=1).simulation
    assert mixed.m == 2 and mixed.n == 3 and mixed.num_trajectories == 8
    np.testing.assert_array_equal(mixed.x, sim.x)
    np.testing.assert_array_equal(np.stack([t.u for t in mixed]), sim.u)
    assert np.stack([t.u for t in mixed]).shape == (8, 61, 2)
    assert mixed.dt == pytest.approx(0.005, abs=1e-15)
    assert mixed.system == "mixed-chains" and mixed.state_names == ("x1", "x2", "x3")
    assert mixed.metadata["generator"]["seed"] == 1
    rebuilt = MultiInput.from_metadata(mixed.metadata["excitation"])
    np.testing.assert_allclose(rebuilt(0.1).numpy(), sim.signal(0.1).numpy(), rtol=0, atol=0)
    noisy = simulate_dataset(MixedChains(), 8, 0.3, 200.0, seed=1, measurement_noise_var=0.1)
    assert 0.2 < np.abs(noisy.x - sim.x).mean() < 0.3  # E|N(0, 0.1)| = 0.252
    with pytest.raises(FlinnError, match="zero-input data of multi-input"):
        simulate_dataset(MixedChains(), 2, 0.1, 200.0, zero_input=True)


def test_window_sampler_keeps_the_input_axis(mixed: Dataset) -> None:
    sampler = WindowSampler(mixed, dtype=torch.float64)
    x, u = sampler.sample(5, 7, np.random.default_rng(0))
    assert x.shape == (5, 8, 3) and u.shape == (5, 8, 2)
    # Each window is 8 consecutive samples of one trajectory, states and inputs together.
    start = int(sampler.starts(7)[3])
    traj, k = divmod(start, 61)
    xw, uw = sampler.gather(np.array([start]), 7)
    trajectory = list(mixed)[traj]
    np.testing.assert_array_equal(xw[0].numpy(), trajectory.x[k : k + 8])
    np.testing.assert_array_equal(uw[0].numpy(), trajectory.u[k : k + 8])


def test_config_gets_the_data_input_count(mixed: Dataset) -> None:
    single = simulate_dataset(C1(), trajectories=3, duration=0.05, rate=200.0, seed=0)
    assert with_data_inputs(single, TINY) is TINY  # m = 1: the very same config
    two = with_data_inputs(mixed, TINY)
    assert two.model.inputs == 2 and two.model.indices is None
    assert two.model.outputs == (0, 2)  # MixedChains.output_states: (x1, x3)
    assert two.replace(model=TINY_MODEL) == TINY  # nothing else changed
    unnamed = Dataset(mixed.x, mixed.u, mixed.dt)  # no system: inferred from the data
    assert with_data_inputs(unnamed, TINY).model.outputs == (0, 2)
    assert with_data_inputs(unnamed, TINY, infer=False).model.outputs is None
    mine = TINY.replace(model=ModelConfig(inputs=2, outputs=(2, 0)))
    assert with_data_inputs(mixed, mine).model.outputs == (2, 0)  # the user's own are kept
    with pytest.raises(ConfigError, match="inputs = 3, but the data have 2"):
        with_data_inputs(mixed, TINY.replace(model=ModelConfig(inputs=3)))
    with pytest.raises(ConfigError, match="inputs = 2, but the data have 1"):
        with_data_inputs(single, TINY.replace(model=ModelConfig(inputs=2)))


def test_a_constant_input_is_named(mixed: Dataset) -> None:
    u = np.stack([t.u for t in mixed]).copy()
    u[:, :, 1] = 0.5
    flat = Dataset(mixed.x, u, mixed.dt, mixed.system, mixed.state_names)
    with pytest.raises(DataError, match="input u2 is constant"):
        prepare(flat, TINY, device="cpu")


def test_training_lowers_the_validation_error(mixed: Dataset, tmp_path: Path) -> None:
    problem, untrained = prepare(mixed, TINY, device="cpu")
    assert problem.u_val.shape[-1] == 2 and untrained.m == 2
    assert untrained.indices == (2, 1)  # default_indices(3, 2)
    before = validation_error(untrained, problem.x_val, problem.u_val)

    result = train(mixed, TINY, tmp_path / "run", device="cpu", progress=False, log=lambda _: None)
    after = validation_error(result.model.cpu(), problem.x_val, problem.u_val)
    assert after < 0.9 * before, (before, after)

    loaded = load_run(tmp_path / "run").model
    assert loaded.m == 2 and loaded.indices == (2, 1) and loaded.config.inputs == 2
    assert validation_error(loaded.cpu(), problem.x_val, problem.u_val) == pytest.approx(
        after, rel=1e-12
    )
    assert "inputs = 2" in (tmp_path / "run" / "config.toml").read_text()


def test_cli_simulate_then_train_the_arm(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "x.npz"
    toml = tmp_path / "tiny.toml"
    toml.write_text(TINY_TOML)
    argv = ["simulate", "--system", "arm", "--trajectories", "4", "--duration", "0.3"]
    assert cli.main([*argv, "--out", str(data)]) == 0
    assert "inputs:       u1, u2" in capsys.readouterr().out
    loaded = Dataset.load(data)
    assert loaded.m == 2 and loaded.system == "two-link-arm"
    run = tmp_path / "run"
    argv = ["train", "--data", str(data), "--epochs", "1", "--config", str(toml)]
    assert cli.main([*argv, "--out", str(run), "--device", "cpu"]) == 0
    assert "training stopped (epochs) after 1 epochs" in capsys.readouterr().out
    model = load_run(run).model
    assert model.m == 2 and model.indices == (2, 2) and model.n == 4
    # The arm's outputs are its joint angles, states (0, 1), not the chain order (0, 2).
    assert model.config.outputs == (0, 1)
    with pytest.warns(UserWarning, match="outside the model's training box"):
        assert model.controller().outputs == (0, 1)  # (1 epoch: x = 0 was never visited)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"inputs": 2, "outputs": [0]}, "needs 2 distinct state indices"),
        ({"inputs": 2, "outputs": [1, 1]}, "needs 2 distinct state indices"),
        ({"inputs": 2, "outputs": [0, -1]}, "sequence of state indices"),
        ({"inputs": 2, "outputs": "01"}, "sequence of state indices"),
    ],
)
def test_model_outputs_are_checked(fields: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        ModelConfig.from_dict(fields)


def test_outputs_beyond_the_states_are_refused() -> None:
    from flinn.models import FLNet

    with pytest.raises(FlinnError, match=r"output state indices \(0, 3\) must be below n = 3"):
        FLNet(3, 0.01, {"inputs": 2, "outputs": [0, 3]})
