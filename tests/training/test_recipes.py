"""Tuned recipes are what their recorded search found, on the data a user's default run uses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flinn.generation import simulate_dataset
from flinn.systems import get_system
from flinn.training import TrainConfig
from flinn.training.problem import dataset_fingerprint
from flinn.training.recipes import GENERIC, RECIPES, default_config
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
    assert default_config(name) == want
    assert record["direction"] == "minimize" and record["trials"]["complete"] >= 3
    # The best score is the minimum over the complete trials the record lists.
    complete = [t for t in record["every_trial"] if t["state"] == "complete"]
    assert min(t["validation_error"] for t in complete) == best["validation_error"]


@pytest.mark.parametrize("name", TUNED)
def test_the_search_ran_on_the_paper_training_set_a_default_run_simulates(name: str) -> None:
    record = _provenance(name)
    data = simulate_dataset(get_system(name), seed=default_config(name).seed)
    assert record["data"]["fingerprint"] == dataset_fingerprint(data)


def test_the_generic_default_is_the_c1_searchs_best_settings() -> None:
    best = _provenance("c1")["best"]
    generic = TrainConfig.from_dict(GENERIC)
    assert apply_params(TrainConfig(), _params(best)).replace(epochs=generic.epochs) == generic
