"""TrainConfig: TOML round trip, validation, curriculum."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from flinn.errors import ConfigError, FlinnError
from flinn.losses import LossWeights
from flinn.models import ModelConfig
from flinn.studies.control import control_a5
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


def test_a_config_written_before_the_one_step_term_keeps_the_paper_loss(tmp_path: Path) -> None:
    """A loss table of a1..a4 (what save_config wrote before L5) reads as a5 = 0, the
    paper's loss, so such a run resumes with the loss it started with."""
    old = "[loss]\na1 = 1.0\na2 = 0.001\na3 = 0.01\na4 = 0.0\n"
    (tmp_path / "old.toml").write_text(old)
    assert load_config(tmp_path / "old.toml").loss.a5 == 0.0
    (tmp_path / "control.toml").write_text("[loss]\na5 = 1.0\n")
    assert load_config(tmp_path / "control.toml").loss == LossWeights(a5=1.0)
    save_config(TrainConfig(loss=LossWeights(a5=1.0)), tmp_path / "new.toml")
    assert load_config(tmp_path / "new.toml").loss.a5 == 1.0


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


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("state_weights = [1.0, -1.0]\n", "state_weights"),  # training would maximise x2's error
        ("state_weights = [0.0, 0.0]\n", "state_weights"),
        ("state_weights = []\n", "state_weights"),
        ("state_weights = [1.0, nan]\n", "state_weights"),
        ("state_weights = [true, 1.0]\n", "state_weights"),
        ("state_weights = 2.0\n", "state_weights"),
        ("plateau_patience = 0\n", "plateau_patience"),
        ("early_stop_patience = -3\n", "early_stop_patience"),
        ("early_stop_patience = 2.5\n", "early_stop_patience"),
        ('normalize_loss = "true"\n', "normalize_loss"),
        ("normalize_loss = 1\n", "normalize_loss"),
        ("curriculum = [10.0, 25]\n", "curriculum"),
        ("curriculum = [10.5]\n", "curriculum"),
        ("curriculum = [true]\n", "curriculum"),
        ('curriculum = "10"\n', "curriculum"),
        ("curriculum = 10\n", "curriculum"),
        ("early_windows = 1.5\n", "early_windows"),
        ("early_windows = -0.1\n", "early_windows"),
        ("early_windows = true\n", "early_windows"),
        ('seed = "1"\n', "seed"),
        ("seed = 1.0\n", "seed"),
        ("seed = true\n", "seed"),  # bool is an int subclass in Python
        ("seed = -1\n", "seed"),
        ("seed = 1979-05-27\n", "seed"),
        ("epochs = true\n", "epochs"),
        ("batch_size = 1.0e2\n", "batch_size"),
        ('learning_rate = "1e-3"\n', "learning_rate"),
        ("learning_rate = true\n", "learning_rate"),
        ('plateau_factor = "0.5"\n', "plateau_factor"),  # was an uncaught TypeError
        ("validation_fraction = false\n", "validation_fraction"),
        ("stage1_fraction = [0.4]\n", "stage1_fraction"),
        ("max_minutes = true\n", "max_minutes"),
        ("eps3 = 0\n", "eps3"),
        ("strategy = 2\n", "strategy"),
        ("strategy = ['joint']\n", "strategy"),
        ("loss = 3\n", "loss"),
        ("[loss]\na6 = 1.0\n", "loss.a6"),
        ("[loss]\na5 = -1.0\n", "LossWeights.a5"),
        ("[loss]\na1 = true\n", "LossWeights.a1"),
        ("[loss]\na2 = -1.0\n", "LossWeights.a2"),
        ("model = 3\n", "config model must be a table"),
        ("[model]\nblocks = true\n", "ModelConfig.blocks"),
        ("[model]\ndtype = ['float32']\n", "ModelConfig.dtype"),
        ('[model]\ncoupling_hidden = "64"\n', "ModelConfig.coupling_hidden"),
        ('"a\\nb" = 1\n', "unknown config key"),
    ],
)
def test_wrong_types_and_values_are_one_line_config_errors(
    tmp_path: Path, text: str, field: str
) -> None:
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ConfigError, match=re.escape(field)) as info:
        load_config(tmp_path / "bad.toml")
    assert "\n" not in str(info.value)


def test_direct_construction_is_validated_too() -> None:
    with pytest.raises(ConfigError, match="state_weights"):
        TrainConfig(state_weights=(1.0, -0.5))
    with pytest.raises(ConfigError, match="seed"):
        TrainConfig(seed=True)
    with pytest.raises(ConfigError, match="bad config change"):
        TrainConfig().replace(epochz=3)
    assert TrainConfig(model={"blocks": 2}).model == ModelConfig(blocks=2)
    assert TrainConfig(curriculum=[3, 5]).curriculum == (3, 5)


def test_written_strings_read_back() -> None:
    """json.dumps wrote DEL raw and astral characters as surrogate pairs: not TOML."""
    from flinn.training import toml_format

    for text in ['quote " and \\ back', "del \x7f, nul \x00, newline \n", "astral \U0001f600"]:
        assert toml_format.tomllib.loads(toml_format.dumps({"key": text})) == {"key": text}


def test_recipes() -> None:
    from flinn.errors import ArgumentError
    from flinn.training.recipes import GENERIC, RECIPES, default_config

    for name in RECIPES:
        assert isinstance(default_config(name.upper()), TrainConfig)
    generic = TrainConfig.from_dict(GENERIC)
    assert default_config(None) == default_config("unknown-system") == generic
    # The two-input systems keep TrainConfig's defaults, under either of their names.
    assert default_config("arm") == default_config("two-link-arm") == TrainConfig()
    with pytest.raises(ArgumentError, match="system must be a name"):
        default_config(3)  # type: ignore[arg-type]


def test_the_control_recipe_in_docs_loads() -> None:
    recipe = Path(__file__).parents[2] / "docs" / "recipes" / "control.toml"
    config = load_config(recipe)
    assert config.loss.a5 == control_a5("c1") == control_a5("c3") == 1.0
    assert config.replace(loss=TrainConfig().loss) == TrainConfig()  # nothing else changed
