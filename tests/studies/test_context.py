"""Reproduction budgets: the built-in ones are epochs (machine-independent), with a guard."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flinn.studies.context import BUDGETS, GUARD_FACTOR, QUICK_MAIN_EPOCHS, Budget, StudyContext
from flinn.systems import get_system
from flinn.training.recipes import default_config


@pytest.mark.parametrize("name", sorted(BUDGETS))
def test_built_in_budgets_give_every_training_a_number_of_epochs(name: str) -> None:
    budget = BUDGETS[name]
    assert budget.main_epochs is not None and set(budget.main_epochs) == set(budget.main_minutes)
    for epochs in (budget.study_epochs, budget.control_epochs, budget.round_epochs):
        assert isinstance(epochs, int) and epochs > 0
    ctx = StudyContext(get_system("c1"), budget, Path("unused"), print, "cpu")
    main = ctx.config(budget.main_minutes["c1"], budget.main_epochs["c1"])
    assert main.epochs == budget.main_epochs["c1"]
    assert main.max_minutes == budget.main_minutes["c1"]  # only a guard
    study = ctx.study_config(strategy="two-stage")
    assert (study.epochs, study.max_minutes, study.strategy) == (
        budget.study_epochs,
        budget.study_minutes,
        "two-stage",
    )


@pytest.mark.parametrize("name", sorted(BUDGETS))
def test_the_paper_systems_main_models_are_their_default_runs(name: str) -> None:
    """Paper: the default runs; quick: the first QUICK_MAIN_EPOCHS epochs of their recipes."""
    budget = BUDGETS[name]
    root = Path(__file__).resolve().parents[2] / "docs" / "results" / "defaults"
    for system in ("c1", "c2", "c3"):
        epochs = default_config(system).epochs
        assert budget.main_epochs[system] == (QUICK_MAIN_EPOCHS if name == "quick" else epochs)
        assert budget.main_epochs[system] <= epochs
        # The guard leaves GUARD_FACTOR times the slowest measured default run.
        runs = json.loads((root / f"{system}-runs.json").read_text())
        wall = max(row[runs["header"].index("wall s")] for row in runs["rows"])
        assert budget.main_minutes[system] * 60 >= GUARD_FACTOR * wall


def test_a_budget_without_epochs_trains_by_the_clock() -> None:
    tiny = Budget("tiny", {"c1": 0.04}, 0.02, "tiny")
    ctx = StudyContext(get_system("c1"), tiny, Path("unused"), print, "cpu")
    config = ctx.study_config()
    assert config.max_minutes == 0.02
    assert config.epochs == default_config("c1").epochs


def test_the_quick_peer_grids_are_parts_of_the_default_grids() -> None:
    """Quick searches fewer settings of each peer's own grid; paper searches them all."""
    from flinn.data import Dataset
    from flinn.evaluation.peers import make_peer

    assert BUDGETS["paper"].peer_grids is None
    grids = BUDGETS["quick"].peer_grids
    assert grids is not None
    assert set(grids) == {"sindyc", "sindyc-discrete", "edmdc", "edmdc-lifted"}
    unused = Dataset.__new__(Dataset)  # the default grids do not look at the data
    sizes = {"sindyc": 8, "sindyc-discrete": 8, "edmdc": 10, "edmdc-lifted": 10}
    for name, keep in grids.items():
        default = make_peer(name).candidates(unused)
        grid = [setting for setting in default if keep(setting)]
        assert 0 < len(grid) < len(default) and len(grid) == sizes[name], name
        assert all(dict(setting) in default for setting in grid), name
