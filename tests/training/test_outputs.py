"""The integrated outputs of a multi-input model (issue 21, item 2): inferred from logs of a
hand-built plant in either state order, refused where the logs do not decide, or given by
name or index; recorded in the run folder and used by the controller."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from flinn.cli import main
from flinn.data import Dataset
from flinn.errors import ConfigError
from flinn.training import TrainConfig, load_config, load_run, save_config
from flinn.training.outputs import choose_outputs, infer_outputs, resolve_outputs
from flinn.training.problem import with_data_inputs

Rates = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _arm_like(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Two coupled pendulum chains, states (q1, q2, dq1, dq2), a full input matrix."""
    q1, q2, d1, d2 = x.T
    dd1 = -9.0 * np.sin(q1) + 2.0 * np.sin(q2 - q1) - 0.1 * d1 + u[:, 0] - 0.4 * u[:, 1]
    dd2 = -4.0 * np.sin(q2) - 1.5 * np.sin(q2 - q1) - 0.1 * d2 - 0.5 * u[:, 0] + 1.2 * u[:, 1]
    return np.stack([d1, d2, dd1, dd2], axis=1)


def _chains_3_1(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """A triple integrator chain x1 <- x2 <- x3 <- u1 beside a first-order x4 <- u2."""
    x1, x2, x3, x4 = x.T
    return np.stack(
        [x2, x3 - 0.3 * np.sin(x1), -x1 - x2 - x3 + u[:, 0] + 0.2 * u[:, 1], -x4 + 2.0 * u[:, 1]],
        axis=1,
    )


def _tanks(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Two tanks at levels ``1 + x``: the pump fills the first, which drains into the second."""
    out1, out2 = (0.8 * np.sqrt(np.maximum(1.0 + x, 0.0))).T
    return np.stack([0.5 * u[:, 0] - out1 + 0.8, out1 - out2], axis=1)


def _all_driven(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Three first-order states, each driven by the inputs: no chain, no output to pick."""
    return np.stack([-x[:, 0] + u[:, 0], -x[:, 1] + u[:, 1], -x[:, 2] + u[:, 0] - u[:, 1]], axis=1)


def _simulate(
    rates: Rates,
    n: int,
    names: tuple[str, ...],
    noise: float = 0.0,
    gain: np.ndarray | None = None,
    dither: float = 1.0,
    m: int = 2,
) -> Dataset:
    """12 trajectories of 2 s at 100 Hz, RK4, ``m`` inputs held over each sample: ``dither``
    times sums of sines, minus ``gain @ x`` (closed-loop logs) where a gain ``(m, n)`` is
    given."""
    rng = np.random.default_rng(0)
    trajectories, steps, dt = 12, 200, 0.01
    t = np.arange(steps + 1) * dt
    freq = rng.uniform(0.2, 3.0, size=(trajectories, m, 4))
    phase = rng.uniform(0, 2 * np.pi, size=(trajectories, m, 4))
    u = np.sin(2 * np.pi * freq[..., None] * t + phase[..., None]).sum(axis=2).transpose(0, 2, 1)
    u = dither * u
    x = np.empty((trajectories, steps + 1, n))
    x[:, 0] = rng.uniform(-1.0, 1.0, size=(trajectories, n))
    for k in range(steps + 1):
        if gain is not None:
            u[:, k] -= x[:, k] @ gain.T
        if k == steps:
            break
        xk, uk = x[:, k], u[:, k]
        k1 = rates(xk, uk)
        k2 = rates(xk + dt / 2 * k1, uk)
        k3 = rates(xk + dt / 2 * k2, uk)
        k4 = rates(xk + dt * k3, uk)
        x[:, k + 1] = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x = x + noise * rng.standard_normal(x.shape)
    return Dataset(x, u if m > 1 else u[..., 0], dt, state_names=names)


@pytest.fixture(scope="module")
def arm() -> Dataset:
    return _simulate(_arm_like, 4, ("q1", "q2", "dq1", "dq2"))


@pytest.mark.parametrize(
    ("order", "outputs"),
    [(("q1", "q2", "dq1", "dq2"), (0, 1)), (("q1", "dq1", "q2", "dq2"), (0, 2))],
)
def test_both_state_orders_give_the_angles(
    arm: Dataset, order: tuple[str, ...], outputs: tuple[int, ...]
) -> None:
    data = arm.with_state_order(order)
    choice = infer_outputs(data)
    assert choice.outputs == outputs
    assert [[order[i] for i in c] for c in choice.chains] == [["q1", "dq1"], ["q2", "dq2"]]
    # The angles get none of the input's direct effect; the rates a clear share of it.
    shares = dict(zip(order, choice.shares, strict=True))
    assert max(shares["q1"], shares["q2"]) < 0.01 < 0.1 < min(shares["dq1"], shares["dq2"])
    assert with_data_inputs(data, TrainConfig()).model.outputs == outputs
    assert "integrated outputs: q1, q2 (inferred from the data" in choice.describe(order)


def test_noisy_logs_still_give_the_angles(arm: Dataset) -> None:
    noisy = _simulate(_arm_like, 4, arm.state_names, noise=1e-3)  # 1e-3 rad, rad/s
    assert infer_outputs(noisy).outputs == (0, 1)
    assert infer_outputs(noisy.with_state_order(("q1", "dq1", "q2", "dq2"))).outputs == (0, 2)


def test_unequal_chains_set_the_indices() -> None:
    data = _simulate(_chains_3_1, 4, ("p", "v", "a", "w"))
    choice = infer_outputs(data)
    assert choice.outputs == (0, 3) and [len(c) for c in choice.chains] == [3, 1]
    model = with_data_inputs(data, TrainConfig()).model
    assert model.outputs == (0, 3) and model.indices == (3, 1)  # not the default (2, 2)


def test_a_plant_without_chains_is_refused_with_what_to_pass() -> None:
    data = _simulate(_all_driven, 3, ("a", "b", "c"))
    with pytest.raises(ConfigError, match="cannot tell the 2 integrated outputs") as err:
        with_data_inputs(data, TrainConfig())
    message = str(err.value)
    assert "pass --outputs with one state name per input" in message and "\n" not in message
    # Named outputs settle it.
    given = TrainConfig(outputs=("a", "c"))
    assert with_data_inputs(data, given).model.outputs == (0, 2)


def test_closed_loop_logs_with_little_dither_are_refused() -> None:
    # Under state feedback the inputs are almost functions of the states, and the fit cannot
    # tell what the input does from what the states do: 1% dither is refused, 100% is read.
    gain = np.array([[10.0, 0.0, 4.0, 0.0], [0.0, 6.0, 0.0, 3.0]])
    names = ("q1", "q2", "dq1", "dq2")
    weak = _simulate(_arm_like, 4, names, noise=1e-3, gain=gain, dither=0.01)
    with pytest.raises(ConfigError, match=r"the inputs follow the states: .* u1 0\.\d%"):
        infer_outputs(weak)
    strong = _simulate(_arm_like, 4, names, noise=1e-3, gain=gain, dither=1.0)
    assert infer_outputs(strong).outputs == (0, 1)


def test_outputs_by_name_index_or_digits(arm: Dataset) -> None:
    names = arm.state_names
    assert resolve_outputs(["q1", "q2"], names, 2) == (0, 1)
    assert resolve_outputs([0, 2], names, 2) == (0, 2)
    assert resolve_outputs(["0", "q2"], names, 2) == (0, 1)
    for spec, message in [
        (["q1", "q9"], "'q9' is not a state of the data"),
        ([0, 4], "state index 4 is out of range 0..3"),
        (["q1"], "give 2 distinct states"),
        (["q1", "0"], "give 2 distinct states"),
    ]:
        with pytest.raises(ConfigError, match=message):
            resolve_outputs(spec, names, 2)
    # The config's outputs replace the [model] table's, and a built-in system's come next.
    assert choose_outputs(arm, ["q2", "q1"], (0, 1)).outputs == (1, 0)
    assert choose_outputs(arm, None, (0, 2)).how == "given"
    named = Dataset(arm.x, arm.u, arm.dt, "two-link-arm", arm.state_names)
    assert choose_outputs(named).how == "system two-link-arm"


def test_config_outputs_round_trip_and_are_checked(tmp_path: Path) -> None:
    config = TrainConfig(outputs=("q1", 2))
    save_config(config, tmp_path / "c.toml")
    assert load_config(tmp_path / "c.toml") == config
    for bad in ([], ["q1", "q1"], [1.5], [True], [""]):
        with pytest.raises(ConfigError, match="config outputs must be a list of distinct"):
            TrainConfig(outputs=bad)


TINY = (
    "epochs = 1\nsteps_per_epoch = 2\nbatch_size = 8\nwindow = 5\ncurriculum = []\n"
    "[model]\nalpha_hidden = [8]\nbeta_hidden = [8]\ncoupling_hidden = [8]\n"
)


@pytest.mark.parametrize(
    ("extra", "expected", "how"),
    [
        ([], (0, 2), "inferred from the data"),
        (["--outputs", "q1", "q2"], (0, 2), "given"),
        (["--outputs", "2", "0"], (2, 0), "given"),
    ],
)
def test_train_records_the_outputs_and_the_controller_uses_them(
    arm: Dataset,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    expected: tuple[int, ...],
    how: str,
) -> None:
    logs = tmp_path / "arm.csv"
    arm.with_state_order(("q1", "dq1", "q2", "dq2")).to_csv(logs)
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    run = tmp_path / "run"
    argv = ["train", "--data", str(logs), "--config", str(config), "--out", str(run), *extra]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "integrated outputs: " in out and f"({how}" in out
    record = json.loads((run / "source.json").read_text())["outputs"]
    assert record["indices"] == list(expected) and record["how"] == how
    assert load_config(run / "config.toml").model.outputs == expected
    model = load_run(run).model
    assert model.config.outputs == expected
    ctrl = model.controller(poles=np.exp(np.array([-3.0, -4.0, -3.5, -4.5]) * model.dt))
    assert tuple(ctrl.outputs) == expected


def test_train_refuses_ambiguous_logs_before_making_the_run_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = tmp_path / "plant.csv"
    _simulate(_all_driven, 3, ("a", "b", "c")).to_csv(logs)
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    run = tmp_path / "run"
    assert main(["train", "--data", str(logs), "--config", str(config), "--out", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot tell the 2 integrated outputs" in err and "--outputs" in err
    assert len(err.splitlines()) == 1 and not run.exists()


def test_fine_tuning_keeps_the_initial_outputs_or_takes_new_ones(
    arm: Dataset, tmp_path: Path
) -> None:
    logs = tmp_path / "arm.csv"
    arm.with_state_order(("q1", "dq1", "q2", "dq2")).to_csv(logs)
    first = tmp_path / "first"
    assert (
        main(["train", "--data", str(logs), "--config", _tiny(tmp_path), "--out", str(first)]) == 0
    )
    again = ["train", "--init", str(first), "--data", str(logs), "--epochs", "1"]
    assert main([*again, "--out", str(tmp_path / "kept")]) == 0
    assert load_run(tmp_path / "kept").model.config.outputs == (0, 2)
    assert main([*again, "--out", str(tmp_path / "new"), "--outputs", "2", "0"]) == 0
    tuned = load_run(tmp_path / "new").model
    assert tuned.config.outputs == (2, 0)
    # Only the outputs changed, not the architecture.
    assert tuned.config == dataclasses.replace(load_run(first).model.config, outputs=(2, 0))


def _tiny(folder: Path) -> str:
    path = folder / "tiny.toml"
    path.write_text(TINY)
    return str(path)


def test_a_built_in_system_lends_its_outputs_only_to_its_own_columns(arm: Dataset) -> None:
    names = ("q1", "q2", "dq1", "dq2")  # the two-link arm's state names and order
    logs = Dataset(arm.x, arm.u, arm.dt, state_names=names)
    lent = choose_outputs(logs, system="two-link-arm")
    assert lent.outputs == (0, 1) and lent.how == "system two-link-arm"
    reordered = logs.with_state_order(("q1", "dq1", "q2", "dq2"))
    inferred = choose_outputs(reordered, system="two-link-arm")
    assert inferred.outputs == (0, 2) and inferred.how == "inferred from the data"


def test_one_input_infers_its_output_where_it_is_not_the_first_state(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tanks = _simulate(_tanks, 2, ("h1", "h2"), m=1)
    choice = choose_outputs(tanks)
    assert choice is not None and choice.outputs == (1,) and choice.chains == ((1, 0),)
    assert choose_outputs(tanks.with_state_order(("h2", "h1"))) is None  # x1: as before
    assert choose_outputs(tanks, system="c1") is None  # a built-in system's: x1
    logs, config, run = tmp_path / "tanks.csv", tmp_path / "tiny.toml", tmp_path / "run"
    tanks.to_csv(logs)
    config.write_text(TINY)
    assert main(["train", "--data", str(logs), "--config", str(config), "--out", str(run)]) == 0
    assert json.loads((run / "source.json").read_text())["outputs"]["states"] == ["h2"]
    model = load_run(run).model
    assert model.config.outputs == (1,)
    assert tuple(model.controller(poles=np.exp(np.array([-1.0, -1.5]) * model.dt)).outputs) == (1,)
    printed = capsys.readouterr().out
    assert "integrated outputs: h2 (inferred from the data: h2 <- h1 <- u)" in printed
    export = ["export", "--model", str(run), "--format", "numpy", "--poles", "-1", "-1.5"]
    assert main([*export, "--out", str(tmp_path / "ctl.npz")]) == 0
    assert "integrator on h2" in capsys.readouterr().out
