"""TrainConfig: TOML round trip, validation, curriculum."""

from __future__ import annotations

from pathlib import Path

import pytest

from flinn.errors import FlinnError
from flinn.models import ModelConfig
from flinn.training import TrainConfig, load_config, save_config


def test_toml_round_trip_is_exact(tmp_path: Path) -> None:
    config = TrainConfig(
        epochs=7,
        curriculum=(3, 5),
        state_weights=(4.0, 1.0),
        eps3=2.5,
        model=ModelConfig(coupling_hidden=(16,), blocks=2, dtype="float64"),
    )
    save_config(config, tmp_path / "c.toml")
    assert load_config(tmp_path / "c.toml") == config
    text = (tmp_path / "c.toml").read_text()
    assert "[model]" in text and "blocks = 2" in text


def test_partial_file_takes_defaults(tmp_path: Path) -> None:
    (tmp_path / "p.toml").write_text("epochs = 3\n[model]\nblocks = 2\n")
    config = load_config(tmp_path / "p.toml")
    assert config.epochs == 3 and config.model.blocks == 2
    assert config.batch_size == TrainConfig().batch_size


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("epochz = 3\n", "unknown config key"),
        ("epochs = 0\n", "epochs must be a positive integer"),
        ("strategy = 'magic'\n", "strategy must be one of"),
        ("validation_fraction = 1.5\n", "validation_fraction"),
        ("[model]\nwidth = 3\n", "no field"),
        ("epochs = [\n", "not valid TOML"),
    ],
)
def test_bad_config_files(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(FlinnError, match=message):
        load_config(tmp_path / "bad.toml")


def test_missing_file() -> None:
    with pytest.raises(FlinnError, match="does not exist"):
        load_config("/nonexistent/config.toml")


def test_curriculum_then_final_window() -> None:
    config = TrainConfig(window=40, curriculum=(5, 10, 80), curriculum_epochs=2)
    # 80 is not shorter than the final window, so it is skipped
    assert [config.window_for_epoch(e) for e in range(6)] == [5, 5, 10, 10, 40, 40]


def test_two_stage_switches_the_input_form() -> None:
    assert TrainConfig(strategy="two-stage").model.input_form == "gamma-beta"
    assert TrainConfig().model.input_form == "alpha-beta"
