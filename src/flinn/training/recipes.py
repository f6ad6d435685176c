"""Named training recipes: the default configuration for each of the paper's systems.

A tuned recipe is the best trial of a hyper-parameter search (``docs/recipes/tune_fast.py``:
Optuna TPE with a median pruner, every trial the same minutes on one thread, scored on the
validation split held out of the paper's training set) plus the epochs that trial ran, so
the trial's settings on the paper's set (seed 0) repeat the trial exactly on any machine. Each
search's record (space, every trial, the best score, the data's fingerprint) is
``docs/recipes/<name>/provenance.json``; a test checks that the recipe is its best trial.

A recipe may add the one-step loss term ``a5`` on top of its trial (:data:`DEFAULT_A5`),
chosen afterwards from closed-loop and open-loop measurements over 3 seeds
(docs/default_model.md): the searches scored open-loop prediction alone, with the paper's
loss. :func:`paper_config` is the trial itself, with the paper's loss (``flinn reproduce``).
A system's default run may also simulate another training set than the paper's for its
predictor (:data:`TRAINING_SETS`); its control model keeps the paper's.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ..errors import ArgumentError
from ..losses import LossWeights
from ..systems import SYSTEMS, get_system
from .config import TrainConfig, changed_keys, load_config

__all__ = [
    "DEFAULT_A5",
    "GENERIC",
    "RECIPES",
    "TUNED",
    "ChosenConfig",
    "choose_config",
    "default_config",
    "default_training_set",
    "paper_config",
]

#: The settings of the C1 search's best trial (docs/recipes/c1/provenance.json).
_C1_BEST: dict = {
    "learning_rate": 0.006920174983227734,
    "batch_size": 256,
    "window": 100,
    "curriculum_epochs": 5,
    "plateau_patience": 9,
    "model": {"coupling_hidden": [32, 32], "alpha_hidden": [32, 32], "beta_hidden": [32, 32]},
}

#: The default for data flinn has no recipe for (``flinn train --data`` on a user's logs, any
#: name not in :data:`RECIPES`): C1's winning settings, which also came second of eight on
#: C2's data (validation error 0.0402 after 5 minutes, the best 0.0392) and second of eight
#: on C3's (0.0759, the best 0.0493); the same trial in all three searches
#: (docs/recipes/*/provenance.json, trial 2). 100 epochs: about 7.5 minutes on data the size
#: of the paper's C2 set (3,500 trajectories) and 7 on C1's here, on one thread.
GENERIC: dict = {**_C1_BEST, "epochs": 100}

#: Per-system tuned settings, with the paper's loss. The two-input systems keep TrainConfig's
#: own defaults (not tuned): their reproduction budgets were calibrated with them
#: (``flinn.studies.context``).
TUNED: dict[str, dict] = {
    # Trial 2 of 12 (5 complete, 7 pruned) of 3.5 minutes each: validation error 0.0468,
    # against 0.0494 for TrainConfig's default after 10 minutes
    # (docs/results/before-recipes/c1-paper).
    "c1": {**_C1_BEST, "epochs": 52},
    # Trial 0 of 8 (5 complete, 3 pruned) of 5 minutes each: validation error 0.0392,
    # against 0.0470 for TrainConfig's default after 15 minutes
    # (docs/results/before-recipes/c2-paper).
    "c2": {
        "learning_rate": 0.0019623393773776725,
        "batch_size": 64,
        "window": 50,
        "curriculum_epochs": 5,
        "plateau_patience": 15,
        "model": {"coupling_hidden": [32, 32], "alpha_hidden": [64, 64], "beta_hidden": [32, 32]},
        "epochs": 132,
    },
    # Trial 6 of 8 (7 complete, 1 pruned) of 5 minutes each: validation error 0.0493,
    # against 0.0640 for TrainConfig's default after 15 minutes
    # (docs/results/before-recipes/c3-paper).
    "two-link-arm": {},
    "mixed-chains": {},
    "c3": {
        "learning_rate": 0.006673011793221953,
        "batch_size": 64,
        "window": 100,
        "curriculum_epochs": 2,
        "plateau_patience": 12,
        "model": {"coupling_hidden": [32, 32], "alpha_hidden": [32, 32], "beta_hidden": [32, 32]},
        "epochs": 107,
    },
}


#: The one-step term ``a5`` a system's default adds to its tuned settings, where it is not the
#: paper's 0 (docs/default_model.md, 3 seeds each, no identification round). C3: with
#: ``a5 = 1`` every loop settles, within 1.5x of the exact law's median settling time on two
#: seeds of three (1.55x on the third), and the model stays below the analytic baseline at
#: 0.5-2 s on every state; with ``a5 = 0`` the median settling time is above 1.5x on every
#: seed. Its offset (Coulomb stick-slip) is above 2x the exact law's on two seeds of three.
#: C1 stays at 0: neither 0.1 nor 1 meets its closed-loop targets without an identification
#: round, and both lose the open-loop one.
DEFAULT_A5: dict[str, float] = {"c3": 1.0}

#: Per-system defaults: :data:`TUNED` with :data:`DEFAULT_A5` laid over.
RECIPES: dict[str, dict] = {
    name: {**tuned, "loss": {"a5": DEFAULT_A5[name]}} if name in DEFAULT_A5 else tuned
    for name, tuned in TUNED.items()
}


#: The training set ``flinn train --system NAME`` simulates, where it is not the paper's:
#: ``trajectories`` runs of ``duration`` s. C1: 300 runs of 0.2 s, as many samples as the
#: paper's 30 of 2 s and ten times the starts; its x1 error at 0.1 s falls from 3.39x to
#: 1.167x the analytic baseline over 3 seeds, and every state stays below the baseline at
#: 0.5-2 s (docs/default_model.md, "C1's default data"). The reproductions, the tuning
#: searches and ``flinn simulate`` keep the paper's sets.
TRAINING_SETS: dict[str, dict[str, int | float]] = {"c1": {"trajectories": 300, "duration": 0.2}}


def default_training_set(system: str) -> dict[str, int | float]:
    """``simulate_dataset``'s size arguments for the default run of a built-in system:
    ``{"trajectories": N, "duration": seconds}``, or ``{}`` for the paper's own set."""
    return dict(TRAINING_SETS.get(_system_name(system), {}))


def default_config(system: str | None) -> TrainConfig:
    """The recipe for a registered system name, or :data:`GENERIC` (None: a user's data)."""
    _check_name(system)
    return TrainConfig.from_dict(RECIPES.get(_system_name(system), GENERIC))


def paper_config(system: str | None) -> TrainConfig:
    """:func:`default_config` with the paper's loss (``a5 = 0``): the tuned trial itself, what
    ``flinn reproduce`` trains its main models with."""
    config = default_config(system)
    return config.replace(loss=dataclasses.replace(config.loss, a5=LossWeights.a5))


def _check_name(system: object) -> None:
    if system is not None and not isinstance(system, str):
        raise ArgumentError(f"system must be a name or None, got {type(system).__name__}")


def _system_name(system: str | None) -> str:
    """A built-in system's own name (``"two-link-arm"`` for ``"arm"``), else the name."""
    name = (system or "").lower()
    return get_system(name).name if name in SYSTEMS else name


@dataclass(frozen=True)
class ChosenConfig:
    """A run's configuration and where it came from.

    Attributes:
        config: the configuration.
        recipe: ``"c1"`` (a system's recipe), ``"generic"`` (:data:`GENERIC`), or "the
            initial model's own (PATH)": the configuration file a fine-tune starts from.
        path: the ``--config`` file laid over the recipe, or None.
        overridden: the keys of the recipe that the file changed (``loss.a5``).
    """

    config: TrainConfig
    recipe: str
    path: Path | None = None
    overridden: tuple[str, ...] = ()

    def describe(self) -> str:
        """One line for the log: which recipe, and what the file changed in it."""
        recipe = (
            f"the {self.recipe} recipe" if self.recipe in (*RECIPES, "generic") else self.recipe
        )
        if self.path is None:
            return f"config: {recipe}"
        if not self.overridden:
            return f"config: {recipe}; {self.path} changes none of its values"
        keys = ", ".join(self.overridden)
        return f"config: {recipe} with {keys} from {self.path}"


def choose_config(
    system: str | None, path: str | Path | None = None, base: str | Path | None = None
) -> ChosenConfig:
    """The recipe of ``system`` (:func:`default_config`), or the configuration file ``base``
    (a fine-tuned model's own), with the TOML file ``path`` laid over it: the file's keys
    replace the recipe's, the rest stay the recipe's (a ``[loss]`` or ``[model]`` table
    replaces only the keys it names)."""
    if base is not None:
        recipe, name = load_config(base), f"the initial model's own ({base})"
    else:
        recipe, name = default_config(system), _system_name(system)
        name = name if name in RECIPES else "generic"
    if path is None:
        return ChosenConfig(recipe, name)
    config = load_config(path, base=recipe)
    return ChosenConfig(config, name, Path(path), tuple(changed_keys(recipe, config)))
