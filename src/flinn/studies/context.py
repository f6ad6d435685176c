"""What every study of a reproduction shares: the budget, the system, folders, training, data."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..data import Dataset
from ..evaluation.metrics import ErrorStats
from ..generation import simulate_dataset
from ..models import FLNet
from ..systems import ControlAffineSystem
from ..training import TrainConfig, TrainingResult, train
from ..training.recipes import default_config

__all__ = ["BUDGETS", "TEST_SEED", "Budget", "StudyContext", "compare"]

#: Seed of the fresh test trajectories (the training data uses seed 0).
TEST_SEED = 1000


@dataclass(frozen=True)
class Budget:
    """How long each training may run (minutes of wall clock on this machine).

    Attributes:
        name: "quick" or "paper".
        main_minutes: the main model's training, per system name (``system.name``).
        study_minutes: each extra training of the studies (L4, two-stage, noise).
        description: one line for the report.
        test_trajectories: fresh test trajectories (the paper's 50).
        train_trajectories, duration: override the paper's data sizes (tests use this).
        control_minutes: the control study's training with the one-step term.
        round_minutes: its identification round (fine-tuning on closed-loop logs).
        round_runs, round_duration: closed-loop runs logged for the round, seconds each.
        control_starts, control_duration: the closed-loop benchmark's initial states and
            seconds per run.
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


BUDGETS = {
    "quick": Budget(
        "quick",
        {"c1": 1.0, "c2": 3.0, "c3": 3.0, "two-link-arm": 3.0, "mixed-chains": 2.0},
        0.5,
        "QUICK budget: minutes of training per model, a first look at the method - not the "
        "paper's full training; numbers improve with --budget paper",
        round_runs=20,
        control_starts=4,
    ),
    "paper": Budget(
        "paper",
        # The arm: 25 minutes (1 thread, a shared machine) took the learned model below the
        # wrong-model baseline at 0.5-2 s on every state (docs/results/arm).
        {"c1": 10.0, "c2": 15.0, "c3": 15.0, "two-link-arm": 25.0, "mixed-chains": 15.0},
        6.0,
        "PAPER budget: the paper's data sizes and a full training (wall-clock capped)",
        control_minutes=8.0,
        round_minutes=4.0,
        control_starts=20,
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
    overrides them. ``figures`` maps a figure key to its PNG, relative to ``out``.
    """

    def __init__(
        self,
        system: ControlAffineSystem,
        budget: Budget,
        out: Path,
        say: Callable[[str], None],
        device: str,
    ) -> None:
        self.system, self.budget, self.out, self.say, self.device = (
            system,
            budget,
            out,
            say,
            device,
        )
        self.figures: dict[str, str] = {}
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

    def config(self, minutes: float, **changes: Any) -> TrainConfig:
        """The system's default configuration with a wall-clock cap of ``minutes``."""
        return default_config(self.system.name).replace(max_minutes=minutes, **changes)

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
            f"[{self.system.name}] training '{name}' "
            f"({config.max_minutes:g} min budget, {config.strategy})"
        )
        return train(
            data,
            config,
            self.out / "runs" / name,
            zero_input=zero_input,
            default_state_weights=self.paper.state_weights,
            device=self.device,
            init=init,
        )

    def reference(self, train: Dataset) -> TrainingResult:
        """Joint training without L4 at the study budget: the L4 and two-stage reference."""
        if self._reference is None:
            self._reference = self.train("joint", train, self.config(self.budget.study_minutes))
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
