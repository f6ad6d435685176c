"""What every study of a reproduction shares: the budget, the system, folders, training, data."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..data import Dataset
from ..evaluation.metrics import ErrorCurve, ErrorStats
from ..generation import simulate_dataset
from ..models import FLNet
from ..systems import ControlAffineSystem
from ..training import TrainConfig, TrainingResult, train
from ..training.recipes import default_config, paper_config

__all__ = [
    "BUDGETS",
    "QUICK_MAIN_EPOCHS",
    "QUICK_PEER_GRIDS",
    "TEST_SEED",
    "Budget",
    "StudyContext",
    "compare",
]

#: Seed of the fresh test trajectories (the training data uses seed 0).
TEST_SEED = 1000


@dataclass(frozen=True)
class Budget:
    """How long each training runs: a number of epochs, with a wall-clock guard.

    With ``*_epochs`` set, each training runs that many epochs (50 optimizer steps each), so a
    seeded reproduction gives the same numbers on any machine; the ``*_minutes`` are then
    only a guard against a machine far slower than expected, and a report names a training
    that the guard stopped ("time-budget"). With ``*_epochs`` None (small test budgets), the
    minutes are the budget.

    Attributes:
        name: "quick" or "paper".
        main_minutes: the main model's guard (or budget), per system name (``system.name``).
        study_minutes: each extra training of the studies (L4, two-stage, noise).
        description: one line for the report.
        test_trajectories: fresh test trajectories (the paper's 50).
        train_trajectories, duration: override the paper's data sizes (tests use this).
        control_minutes: the control study's training with the one-step term.
        round_minutes: its identification round (fine-tuning on closed-loop logs).
        round_runs, round_duration: closed-loop runs logged for the round, seconds each.
        control_starts, control_duration: the closed-loop benchmark's initial states and
            seconds per run.
        main_epochs, study_epochs, control_epochs, round_epochs: the epochs of the same
            trainings (None: train until the minutes are spent).
        peer_grids: for some peers, by name, which settings of the peer's default grid
            to search (a test of one setting); a peer not named searches its whole default
            grid, as every peer does where this is None.
    """

    name: str
    main_minutes: dict[str, float]
    study_minutes: float
    description: str
    test_trajectories: int = 50
    train_trajectories: int | None = None
    duration: float | None = None
    control_minutes: float = 1.0
    round_minutes: float = 0.5
    round_runs: int = 40
    round_duration: float = 2.0
    control_starts: int = 8
    control_duration: float = 5.0
    main_epochs: dict[str, int] | None = None
    study_epochs: int | None = None
    control_epochs: int | None = None
    round_epochs: int | None = None
    peer_grids: Mapping[str, Callable[[Mapping[str, Any]], bool]] | None = None


#: The built-in budgets' guards are this many times the wall clock their epochs took.
GUARD_FACTOR = 3.0


def _recipe_epochs(*systems: str) -> dict[str, int]:
    """The epochs of each system's tuned recipe (its default run)."""
    return {name: default_config(name).epochs for name in systems}


# Epochs. C1-C3's main models: paper, their recipes' own epochs, the default run `flinn train
# --system NAME` (3.5-4.6 min each here, docs/results/defaults), with a 15-minute guard;
# quick, QUICK_MAIN_EPOCHS epochs of the same recipe (on C1, the curriculum's 15
# and 5 at the full window: about 45 s of one core).
# The two-input systems (no tuned recipe, TrainConfig()): what the former wall-clock budgets
# reached on the 2-core reference machine, one torch thread (docs/results/arm-paper and
# mixed-paper: 104 epochs in 25 min and 91 in 15; quick: those rates times 3 and 2 min).
# The C1 studies and the control study, with the C1 recipe: paper the recipe's 52 epochs, the
# control study's identification round half of that. Quick is a smoke test for `make
# reproduce` (its studies side by side in the 5 minutes on 2 cores that issue 22 asks; its
# CPU in docs/studies.md, "How long quick takes"): 10 epochs per study (the curriculum's
# windows 10 and 25, about 20 s of one core each), 5 for the round, 20 test trajectories, 10
# logged runs, 3 benchmark starts, and the peers' smaller grids (QUICK_PEER_GRIDS).
# The guards leave room for the arm, whose TrainConfig() epochs take about 14 s (52 epochs:
# about 12 min).
QUICK_MAIN_EPOCHS = 20


def _quick_sindyc(setting: Mapping[str, Any]) -> bool:
    """SINDYc's quick settings: degrees 2 and 3, the plain polynomial and the Fourier library
    with its products, thresholds 0 and 0.01 (8 of its 27)."""
    library = (setting["fourier"], setting["products"])
    return setting["degree"] <= 3 and library != (1, False) and setting["threshold"] <= 0.01


def _quick_edmdc(setting: Mapping[str, Any]) -> bool:
    """EDMDc's quick settings: every polynomial one, the RBF dictionaries of 25 and 50
    centres of widths 1 and 2 at the small ridge (10 of its 24)."""
    if setting["dictionary"] == "poly":
        return True
    return setting["centers"] <= 50 and setting["width"] >= 1.0 and setting["ridge"] == 1e-8


# The peers' quick grids (issue 22: `make reproduce` in 5 minutes on 2 cores): the settings
# of each peer's own grid (its ``candidates``) that these keep. The default grids (27 SINDYc
# settings, 24 EDMDc ones) took about 40 % of the quick run's CPU, most of it in the
# settings that cost most and won nothing on C1: SINDYc's degree-4 libraries (60 % of its
# search; sindyc-discrete's (4, 1, True, 0.01) scored 0.0004966 on validation, as
# (3, 1, True, 0.01) did), EDMDc's 100-centre RBFs and the large ridge (it lost to the small
# one at every setting). The paper budget searches the default grids.
QUICK_PEER_GRIDS: dict[str, Callable[[Mapping[str, Any]], bool]] = {
    "sindyc": _quick_sindyc,
    "sindyc-discrete": _quick_sindyc,
    "edmdc": _quick_edmdc,
    "edmdc-lifted": _quick_edmdc,
}
BUDGETS = {
    "quick": Budget(
        "quick",
        {"c1": 15.0, "c2": 15.0, "c3": 15.0, "two-link-arm": 9.0, "mixed-chains": 6.0},
        3.0,
        "QUICK budget: a smoke test - 20 epochs for the main model, 10 for each study, 20 "
        "test trajectories, the peers' smaller grids; the numbers come with --budget paper",
        test_trajectories=20,
        round_runs=10,
        control_starts=3,
        control_minutes=9.0,
        round_minutes=5.0,
        main_epochs={
            **{name: QUICK_MAIN_EPOCHS for name in ("c1", "c2", "c3")},
            "two-link-arm": 12,
            "mixed-chains": 12,
        },
        study_epochs=10,
        control_epochs=10,
        round_epochs=5,
        peer_grids=QUICK_PEER_GRIDS,
    ),
    "paper": Budget(
        "paper",
        {"c1": 15.0, "c2": 15.0, "c3": 15.0, "two-link-arm": 75.0, "mixed-chains": 45.0},
        12.0,
        "PAPER budget: the paper's data sizes and full trainings (a fixed number of epochs)",
        control_minutes=30.0,
        round_minutes=15.0,
        control_starts=20,
        main_epochs={
            **_recipe_epochs("c1", "c2", "c3"),
            "two-link-arm": 104,
            "mixed-chains": 91,
        },
        study_epochs=52,
        control_epochs=52,
        round_epochs=26,
    ),
}


def _ratio(a: dict[str, Any], b: dict[str, Any]) -> list[list[float | None]]:
    """Element-wise ratio of two mean-error tables (None where the second is 0)."""
    num, den = np.asarray(a["mean_abs_error"]), np.asarray(b["mean_abs_error"])
    return [
        [float(x / y) if y > 0 else None for x, y in zip(rn, rd, strict=True)]
        for rn, rd in zip(num, den, strict=True)
    ]


def compare(first: str, a: ErrorStats, second: str, b: ErrorStats) -> dict[str, Any]:
    """Two error tables and their ratio, as metrics.json stores every comparison."""
    ja, jb = a.to_json(), b.to_json()
    return {first: ja, second: jb, f"ratio_{first}_to_{second}": _ratio(ja, jb)}


class StudyContext:
    """One reproduction's shared state: system, budget, report folder, log, figures.

    ``paper`` holds the data sizes in force: the system's paper set-up unless the budget
    overrides them. ``figures`` maps a figure key to its PNG, relative to ``out``; ``curves``
    maps a method ("learned", "analytic") to its error curve on the test trajectories, set by
    the long-horizon study for the studies that plot other methods beside them. ``progress``:
    trainings and simulations show progress bars (off in worker processes, whose bars would
    interleave).
    """

    def __init__(
        self,
        system: ControlAffineSystem,
        budget: Budget,
        out: Path,
        say: Callable[[str], None],
        device: str,
        progress: bool = True,
    ) -> None:
        self.system, self.budget, self.out, self.say, self.device = (
            system,
            budget,
            out,
            say,
            device,
        )
        self.progress = progress
        self.figures: dict[str, str] = {}
        self.curves: dict[str, ErrorCurve] = {}
        self.paper = dataclasses.replace(
            system.paper,
            trajectories=budget.train_trajectories or system.paper.trajectories,
            duration=budget.duration or system.paper.duration,
        )
        self._reference: TrainingResult | None = None

    @property
    def state_names(self) -> list[str]:
        return list(self.system.state_names)

    @property
    def state_units(self) -> list[str]:
        return list(self.system.state_units)

    def figure_path(self, key: str) -> Path:
        """Where figure ``key`` is written (without a suffix)."""
        return self.out / "figures" / key

    def figure(self, key: str, paths: list[Path]) -> None:
        """Record the PNG among ``paths`` as figure ``key`` of the report."""
        png = next(p for p in paths if p.suffix == ".png")
        self.figures[key] = str(png.relative_to(self.out))

    def config(self, minutes: float, epochs: int | None = None, **changes: Any) -> TrainConfig:
        """The system's tuned configuration with the paper's loss
        (:func:`~flinn.training.recipes.paper_config`) for ``epochs`` epochs with a
        wall-clock guard of ``minutes`` (``epochs`` None: the minutes are the budget)."""
        if epochs is not None:
            changes["epochs"] = epochs
        return paper_config(self.system.name).replace(max_minutes=minutes, **changes)

    def study_config(self, **changes: Any) -> TrainConfig:
        """The configuration of a study's extra training (L4, two-stage, noise)."""
        return self.config(self.budget.study_minutes, self.budget.study_epochs, **changes)

    def train(
        self,
        name: str,
        data: Dataset,
        config: TrainConfig,
        zero_input: Dataset | None = None,
        init: FLNet | None = None,
    ) -> TrainingResult:
        """Train into ``runs/<name>`` of the report folder (from ``init``'s weights if given)."""
        self.say(
            f"[{self.system.name}] training '{name}' ({config.epochs} epochs at most, "
            f"{config.max_minutes:g} min guard, {config.strategy})"
        )
        return train(
            data,
            config,
            self.out / "runs" / name,
            zero_input=zero_input,
            init=init,
            **self.train_options(),
        )

    def train_options(self) -> dict[str, Any]:
        """The options every training of the report gets: the paper's state weights, the
        device, the progress bar."""
        return {
            "default_state_weights": self.paper.state_weights,
            "device": self.device,
            "progress": self.progress,
        }

    def reference(self, train: Dataset) -> TrainingResult:
        """Joint training without L4 at the study budget: the L4 and two-stage reference."""
        if self._reference is None:
            self._reference = self.train("joint", train, self.study_config())
        return self._reference

    def simulate(self, trajectories: int, seed: int, **options: Any) -> Dataset:
        """Trajectories of the paper's duration and rate (``options`` to simulate_dataset)."""
        return simulate_dataset(
            self.system,
            trajectories=trajectories,
            seed=seed,
            duration=self.paper.duration,
            rate=self.paper.rate,
            **options,
        )
