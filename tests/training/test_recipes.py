"""Tuned recipes are what their recorded search found, on the data a user's default run uses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flinn.errors import ConfigError
from flinn.generation import simulate_dataset
from flinn.losses import LossWeights
from flinn.systems import get_system
from flinn.training import TrainConfig, save_config
from flinn.training.problem import dataset_fingerprint
from flinn.training.recipes import (
    DEFAULT_A5,
    GENERIC,
    RECIPES,
    choose_config,
    default_config,
    default_training_set,
    paper_config,
)
from flinn.training.tuning import apply_params

ROOT = Path(__file__).resolve().parents[2]
TUNED = sorted(name for name in RECIPES if (ROOT / "docs/recipes" / name).is_dir())


def _provenance(name: str) -> dict:
    return json.loads((ROOT / "docs/recipes" / name / "provenance.json").read_text())


def _params(best: dict) -> dict:
    """The best trial's values as TrainConfig takes them (widths labels become tuples)."""
    out = {}
    for key, value in best["params"].items():
        if isinstance(value, str) and "x" in value:
            value = tuple(int(w) for w in value.split("x"))
        out[key] = value
    return out


def test_the_paper_systems_have_tuned_recipes() -> None:
    assert "c1" in TUNED


@pytest.mark.parametrize("name", TUNED)
def test_a_tuned_recipe_is_its_searchs_best_trial_with_that_trials_epochs(name: str) -> None:
    record = _provenance(name)
    best = record["best"]
    want = apply_params(TrainConfig(), _params(best)).replace(epochs=best["epochs"])
    # With the paper's loss, the search's loss, the recipe is the trial (flinn reproduce
    # trains it); the default adds only the one-step term chosen afterwards from closed-loop
    # measurements (docs/default_model.md), and nothing else.
    assert paper_config(name) == want
    assert default_config(name) == want.replace(loss=LossWeights(a5=DEFAULT_A5.get(name, 0.0)))
    assert "loss.a5" not in record["search_space"] and record["base_config"]["loss"]["a5"] == 0
    assert record["direction"] == "minimize" and record["trials"]["complete"] >= 3
    # The best score is the minimum over the complete trials the record lists.
    complete = [t for t in record["every_trial"] if t["state"] == "complete"]
    assert min(t["validation_error"] for t in complete) == best["validation_error"]


def test_c1s_default_set_is_the_papers_samples_from_ten_times_the_starts() -> None:
    # docs/default_model.md, "C1's default data": the predictor's set of flinn train
    # --system c1; the paper's set stays the control model's, the reproductions' and the
    # searches'.
    sizes, paper = default_training_set("c1"), get_system("c1").paper
    assert sizes["trajectories"] == 10 * paper.trajectories
    samples = sizes["trajectories"] * sizes["duration"]
    assert samples == pytest.approx(paper.trajectories * paper.duration)
    assert all(default_training_set(name) == {} for name in ("c2", "c3", "arm", "mixed"))
    assert default_training_set("two-link-arm") == {}


@pytest.mark.parametrize("name", TUNED)
def test_the_search_ran_on_the_paper_training_set_a_default_run_simulates(name: str) -> None:
    # The paper's set: the predictor's of a default run, or on C1 its control model's.
    record = _provenance(name)
    data = simulate_dataset(get_system(name), seed=default_config(name).seed)
    assert default_config(name).seed == paper_config(name).seed
    assert record["data"]["fingerprint"] == dataset_fingerprint(data)


def test_the_generic_default_is_the_c1_searchs_best_settings() -> None:
    best = _provenance("c1")["best"]
    generic = TrainConfig.from_dict(GENERIC)
    assert apply_params(TrainConfig(), _params(best)).replace(epochs=generic.epochs) == generic


def test_a_config_file_is_laid_over_the_systems_recipe(tmp_path: Path) -> None:
    # The README's control recipe names only loss.a5: the rest is C1's tuned recipe (52
    # epochs, its learning rate and widths), not TrainConfig's defaults (300 epochs).
    chosen = choose_config("c1", ROOT / "docs/recipes/control.toml")
    recipe = default_config("c1")
    assert chosen.config == recipe.replace(loss=LossWeights(a5=1.0))
    assert chosen.config.epochs == 52 and chosen.overridden == ("loss.a5",)
    assert chosen.describe() == (
        f"config: the c1 recipe with loss.a5 from {ROOT / 'docs/recipes/control.toml'}"
    )
    # C3's default has the control recipe's a5 already: the file still loads, and says so.
    on_c3 = choose_config("c3", ROOT / "docs/recipes/control.toml")
    assert on_c3.config == default_config("c3") and on_c3.overridden == ()
    assert on_c3.describe().endswith("changes none of its values")
    # A [model] table replaces only the keys it names; a file for user data lies over the
    # generic recipe.
    mine = tmp_path / "mine.toml"
    mine.write_text("epochs = 7\n[model]\nalpha_hidden = [8]\n")
    over = choose_config(None, mine)
    assert over.recipe == "generic" and over.overridden == ("epochs", "model.alpha_hidden")
    generic = TrainConfig.from_dict(GENERIC)
    assert over.config.model.beta_hidden == generic.model.beta_hidden == (32, 32)
    assert over.config.learning_rate == generic.learning_rate
    # A run folder's whole config.toml changes only what differs from the recipe.
    save_config(recipe.replace(seed=3), tmp_path / "run.toml")
    assert choose_config("c1", tmp_path / "run.toml").overridden == ("seed",)
    assert choose_config("c1").describe() == "config: the c1 recipe"
    with pytest.raises(ConfigError, match="unknown config key"):
        choose_config("c1", _write(tmp_path / "bad.toml", "[loss]\na9 = 1\n"))


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path
