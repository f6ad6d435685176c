"""The paper's studies, one module each; :mod:`flinn.reproduce` sequences them into a report."""

from .closed_loop import closed_loop_regulation_study
from .context import BUDGETS, TEST_SEED, Budget, StudyContext, compare
from .l4 import l4_study
from .long_horizon import long_horizon_study, training_data_figure
from .noise import noise_study
from .two_stage import two_stage_study

__all__ = [
    "BUDGETS",
    "TEST_SEED",
    "Budget",
    "StudyContext",
    "closed_loop_regulation_study",
    "compare",
    "l4_study",
    "long_horizon_study",
    "noise_study",
    "training_data_figure",
    "two_stage_study",
]
