"""``flinn train --prior sindyc``: SINDYc's model of the run's training split (never its
validation split) is the prior, saved as ``prior.py`` in the run folder; the run folder can
move with it; the misuses are one line. (An untrained prior model is its prior's feedback
linearization: tests/models/test_prior_model.py.)"""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

import flinn
from flinn import cli
from flinn.data import Dataset
from flinn.errors import ConfigError
from flinn.generation import simulate_dataset
from flinn.models import ModelConfig
from flinn.plants.python_file import load_file_object
from flinn.systems import C1
from flinn.training import TrainConfig, load_config
from flinn.training.config import save_config
from flinn.training.prior import with_prior

pytest.importorskip("pysindy")

from flinn.evaluation.peers.sindyc_control import fit_control_model  # noqa: E402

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
    path = tmp_path_factory.mktemp("sindyc-prior") / "c1.npz"
    simulate_dataset(C1(), trajectories=8, duration=1.0, rate=1000.0, seed=0).save(path)
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory, data: Path) -> Path:
    where = tmp_path_factory.mktemp("sindyc-run")
    config = where / "tiny.toml"
    save_config(TINY, config)
    argv = ["train", "--data", str(data), "--config", str(config), "--prior", "sindyc"]
    assert cli.main([*argv, "--out", str(where / "run"), "--threads", "1"]) == 0
    return where / "run"


def test_the_prior_is_sindycs_fit_of_the_training_split(run: Path, data: Path) -> None:
    config = load_config(run / "config.toml")
    spec = str(config.model.prior)
    assert spec.startswith(f"file:{(run / 'prior.py').resolve()}:MODEL:sha256:")
    assert config.model.input_hold == "foh"  # as for any prior given as the user gives it
    train_split, validation = Dataset.load(data).split(TINY.validation_fraction, TINY.seed)
    assert validation.num_trajectories >= 1
    fitted = fit_control_model(train_split).system
    saved = load_file_object(run / "prior.py", "MODEL", "--prior")()
    assert torch.equal(torch.as_tensor(saved.coefficients), torch.as_tensor(fitted.coefficients))
    on_all = fit_control_model(Dataset.load(data)).system  # what a leak of validation gives
    assert not torch.equal(
        torch.as_tensor(on_all.coefficients), torch.as_tensor(saved.coefficients)
    )


@contextlib.contextmanager
def _moved(run: Path, tmp_path: Path) -> Iterator[Path]:
    """A copy of ``run`` elsewhere, while the run's own ``prior.py`` (its recorded path) is
    gone; the file is put back afterwards, for the module's other tests."""
    moved = tmp_path / "elsewhere"
    shutil.copytree(run, moved)
    shutil.move(str(run / "prior.py"), str(tmp_path / "gone.py"))
    try:
        yield moved
    finally:
        shutil.move(str(tmp_path / "gone.py"), str(run / "prior.py"))


def test_a_moved_run_folder_still_loads(run: Path, tmp_path: Path) -> None:
    with _moved(run, tmp_path) as moved:
        model = flinn.load(moved)
        assert model.has_prior
        with pytest.raises(Exception, match="the file is gone"):
            flinn.load(run)


def test_a_changed_prior_py_is_refused_after_a_move(run: Path, tmp_path: Path) -> None:
    with _moved(run, tmp_path) as moved:
        (moved / "prior.py").write_text((moved / "prior.py").read_text() + "\n# edited\n")
        with pytest.raises(Exception, match="the file is gone .* is another file"):
            flinn.load(moved)  # same name, another SHA-256: not the recorded prior


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("flinn")]
    assert len(err) == 1, err
    return err[0]


def test_sindyc_cannot_fine_tune(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", "--init", str(run), "--prior", "sindyc", "--out", str(tmp_path / "ft")]
    assert cli.main(argv) == 2
    assert "cannot fine-tune" in _one_line(capsys)
    assert not (tmp_path / "ft").exists()


def test_the_python_api_needs_a_run_folder(data: Path) -> None:
    with pytest.raises(ConfigError, match="give run_dir"):
        flinn.fit(Dataset.load(data), TINY, prior="sindyc")


def test_training_without_a_fit_says_how(data: Path) -> None:
    """flinn.training.train has no SINDYc (a layer above it): one line that says what works."""
    config = TINY.replace(model=dataclasses.replace(TINY.model, prior="sindyc"))
    assert with_prior(config, None) is config  # resolved when a run starts, not before
    with pytest.raises(ConfigError, match="fitted to a run's training data"):
        flinn.training.train(Dataset.load(data), config, progress=False)


def test_a_fit_that_is_no_prior_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Eight trajectories of 1 s at 200 Hz (six to train on): the phi of SINDYc's fit is not
    invertible on the data."""
    data = tmp_path / "coarse.npz"
    simulate_dataset(C1(), trajectories=8, duration=1.0, rate=200.0, seed=0).save(data)
    config = tmp_path / "tiny.toml"
    save_config(TINY, config)
    argv = ["train", "--data", str(data), "--config", str(config), "--prior", "sindyc"]
    assert cli.main([*argv, "--out", str(tmp_path / "run")]) == 2
    line = _one_line(capsys)
    assert "--prior sindyc: Newton does not invert" in line and "train without --prior" in line
    assert not (tmp_path / "run").exists()


def test_two_inputs_are_refused_before_the_fit(tmp_path: Path) -> None:
    """A prior has one input: --prior sindyc on two-input logs says so before fitting."""
    from flinn.systems import TwoLinkArm
    from flinn.training.prior import fitted_prior

    logs = simulate_dataset(TwoLinkArm(), trajectories=3, duration=0.2, rate=200.0, seed=0)
    config = TINY.replace(model=dataclasses.replace(TINY.model, prior="sindyc"))

    def fit(*args: object) -> None:
        raise AssertionError("fitted")

    with pytest.raises(ConfigError, match="a prior has one input for now, the data 2"):
        fitted_prior(config, logs, tmp_path / "prior.py", fit)  # type: ignore[arg-type]


def test_the_python_api_fits_and_saves_the_prior(data: Path, tmp_path: Path) -> None:
    model = flinn.fit(Dataset.load(data), TINY, tmp_path / "run", prior="sindyc", progress=False)
    assert model.has_prior and (tmp_path / "run" / "prior.py").is_file()
    spec = str(load_config(tmp_path / "run" / "config.toml").model.prior)
    assert spec.startswith(f"file:{(tmp_path / 'run' / 'prior.py').resolve()}:MODEL:sha256:")
    assert flinn.load(tmp_path / "run").has_prior  # the saved run loads with its prior
