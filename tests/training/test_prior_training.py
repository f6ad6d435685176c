"""``flinn train --prior``: a hostile prior file is one line (exit 2); a prior model saves,
loads and refuses a prior file that is gone or changed; its controller exports as ONNX, the
formats that cannot carry the prior refuse in one line."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
import torch

import flinn
from flinn import cli
from flinn.errors import CheckpointError
from flinn.generation import simulate_dataset
from flinn.models import ModelConfig
from flinn.systems import C1
from flinn.training import TrainConfig
from flinn.training.config import save_config
from flinn.training.prior import with_prior

GOOD = """
import torch
from flinn.systems import FunctionSystem

def f(x):
    return torch.stack([x[:, 1] - 0.25 * x[:, 0] ** 3, -0.25 * x[:, 0] * torch.sin(x[:, 1])], 1)

def g(x):
    return torch.stack([torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])], 1)

PRIOR = FunctionSystem(f, g, dim=2, name="c1-guess")
"""

TINY = TrainConfig(
    epochs=1,
    steps_per_epoch=2,
    batch_size=8,
    window=10,
    curriculum=(5,),
    curriculum_epochs=1,
    model=ModelConfig(alpha_hidden=(8,), beta_hidden=(8,), coupling_hidden=(8,)),
)


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("prior") / "c1.npz"
    simulate_dataset(C1(), trajectories=6, duration=0.2, rate=200.0, seed=0).save(path)
    return path


def _train(tmp_path: Path, data: Path, prior: str, out: str = "run") -> int:
    config = tmp_path / "tiny.toml"
    save_config(TINY, config)
    argv = ["train", "--data", str(data), "--config", str(config), "--prior", prior]
    return cli.main([*argv, "--out", str(tmp_path / out), "--threads", "1"])


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("flinn")]
    assert len(err) == 1, err
    return err[0]


HOSTILE = {
    "wrong shapes": (GOOD.replace("-0.25 * x[:, 0] * torch.sin(x[:, 1])], 1)", "], 1)"), "PRIOR"),
    "NaN": (GOOD.replace("x[:, 1] - 0.25", "float('nan') * x[:, 1] - 0.25"), "PRIOR"),
    "missing NAME": (GOOD, "NOPE"),
    "not a system": (GOOD + "\nNUMBER = 3\n", "NUMBER"),
    "fails to import": ("raise RuntimeError('boom')\n", "PRIOR"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_a_hostile_prior_file_is_one_line(
    case: str, tmp_path: Path, data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source, name = HOSTILE[case]
    prior = tmp_path / "prior.py"
    prior.write_text(source)
    assert _train(tmp_path, data, f"{prior}:{name}") == 2
    assert "--prior" in _one_line(capsys)


def test_a_missing_prior_file_and_nominal_without_a_system_are_one_line(
    tmp_path: Path, data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _train(tmp_path, data, f"{tmp_path / 'none.py'}:PRIOR") == 2
    assert "no such" in _one_line(capsys)
    unnamed = tmp_path / "unnamed.npz"
    dataset = flinn.Dataset.load(data)
    flinn.Dataset(dataset.x, dataset.u, dataset.dt).save(unnamed)
    assert _train(tmp_path, unnamed, "nominal", out="run2") == 2
    assert "--system" in _one_line(capsys)


def test_a_file_prior_model_round_trips_and_refuses_a_changed_file(
    tmp_path: Path, data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    prior = tmp_path / "prior.py"
    prior.write_text(GOOD)
    assert _train(tmp_path, data, f"{prior}:PRIOR") == 0
    model = flinn.load(tmp_path / "run")
    assert model.config.prior.startswith(f"file:{prior.resolve()}:PRIOR:sha256:")
    dataset = flinn.Dataset.load(data)
    x, u = torch.as_tensor(dataset.x[:2].copy()), torch.as_tensor(dataset.u[:2].copy())
    with torch.no_grad():
        first = model.predict(x, u)
        again = flinn.load(tmp_path / "run").predict(x, u)
    assert torch.equal(first, again)
    assert bool(torch.isfinite(first).all())
    code = cli.main(
        ["export", "--model", str(tmp_path / "run"), "--format", "numpy", "--out",
         str(tmp_path / "m.npz"), "--what", "model"]
    )  # fmt: skip
    assert code == 2
    assert "cannot carry a prior's maps" in _one_line(capsys)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tiny data's box may not hold the origin
        code = cli.main(
            ["export", "--model", str(tmp_path / "run"), "--format", "onnx", "--out",
             str(tmp_path / "c.onnx"), "--poles", "-3", "-4", "--u-limit", "5"]
        )  # fmt: skip
    assert code == 0 and (tmp_path / "c.onnx").stat().st_size > 0  # its controller exports
    prior.write_text(GOOD + "\n# edited\n")
    with pytest.raises(CheckpointError, match="changed since the model was trained"):
        flinn.load(tmp_path / "run")
    prior.unlink()
    with pytest.raises(CheckpointError, match="gone"):
        flinn.load(tmp_path / "run")


def test_a_new_prior_model_trains_at_the_prior_learning_rate_unless_one_is_given(
    tmp_path: Path, data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The recipes' rates were tuned without a prior; a prior run takes PRIOR_LEARNING_RATE
    unless --learning-rate or the --config file sets a rate."""
    from flinn.training.config import load_config
    from flinn.training.prior import PRIOR_LEARNING_RATE
    from flinn.training.recipes import GENERIC
    from flinn.training.toml_format import dumps

    assert GENERIC["learning_rate"] != PRIOR_LEARNING_RATE  # the data's recipe has another
    table = TINY.to_dict()
    del table["learning_rate"]
    config = tmp_path / "no-rate.toml"
    config.write_text(dumps(table))
    base = ["train", "--data", str(data), "--config", str(config), "--prior", "nominal"]
    runs = {"default": [], "flag": ["--learning-rate", "0.004"]}
    for name, extra in runs.items():
        argv = [*base, *extra, "--out", str(tmp_path / name), "--threads", "1"]
        assert cli.main(argv) == 0
        runs[name] = load_config(tmp_path / name / "config.toml").learning_rate
    assert runs == {"default": PRIOR_LEARNING_RATE, "flag": 0.004}
    assert f"learning rate {PRIOR_LEARNING_RATE:g}, a new prior model's" in capsys.readouterr().out
    for rate in (0.003, GENERIC["learning_rate"]):  # a rate in the file is the user's too,
        table["learning_rate"] = rate  # the recipe's own included
        config.write_text(dumps(table))
        out = tmp_path / f"file-{rate}"
        assert cli.main([*base, "--out", str(out), "--threads", "1"]) == 0
        assert load_config(out / "config.toml").learning_rate == rate
    from flinn.cli.reference import cli_reference  # what docs/cli.md shows

    (prior_row,) = [row for row in cli_reference().splitlines() if row.startswith("| `--prior`")]
    assert f"trains at learning rate {PRIOR_LEARNING_RATE:g} unless" in prior_row


def test_nominal_prior_of_the_data_system(
    tmp_path: Path, data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _train(tmp_path, data, "nominal") == 0
    model = flinn.load(tmp_path / "run")
    assert model.config.prior == "nominal:c1"
    assert model.config.input_hold == "foh"  # a prior run ramps v unless told otherwise
    capsys.readouterr()
    assert cli.main(["evaluate", "--model", str(tmp_path / "run"), "--data", str(data)]) == 0
    assert "v ramped over each sample" in capsys.readouterr().out  # evaluate says so


def test_a_prior_run_ramps_v_unless_the_config_chose_a_hold() -> None:
    def hold(model: ModelConfig) -> str | None:
        return with_prior(TrainConfig(model=model), "c1").model.input_hold

    assert hold(ModelConfig(prior="nominal")) == "foh"
    assert hold(ModelConfig(prior="nominal", input_hold="zoh")) == "zoh"
    assert hold(ModelConfig()) is None  # no prior: the config as it is (zoh in the model)
    # A recorded prior (a resumed run's config) keeps its hold: none stored is the old hold.
    assert hold(ModelConfig(prior="nominal:c1")) is None
