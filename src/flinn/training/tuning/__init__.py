"""Hyper-parameter search over :class:`~flinn.training.TrainConfig` with Optuna (``flinn tune``).

- :mod:`.space`: what is searched (:data:`SEARCH_SPACE`, :class:`Float`, :class:`Int`,
  :class:`Categorical`, :class:`Widths`) and how a trial's configuration is built;
- :mod:`.storage` and :mod:`.journal`: where the study lives (a database URL or a journal
  file), opened so that workers may start together, a crash cannot tear the journal and a
  dead worker's trial is failed and queued again;
- :mod:`.claims`: what a search may use (its output folder, a study of the same data and
  base configuration);
- :mod:`.provenance`: ``provenance.json`` and ``best_config.toml``;
- :mod:`.search`: the loop, :func:`tune`.

Optuna is optional (``pip install 'flinn[tune]'``) and imported only when a search starts.
"""

from __future__ import annotations

from .claims import BEST_CONFIG, PROVENANCE
from .search import TuneResult, default_study_name, tune
from .space import (
    SEARCH_SPACE,
    Categorical,
    Float,
    Int,
    Parameter,
    Widths,
    apply_params,
    space_to_dict,
    suggest_config,
)
from .storage import require_optuna

__all__ = [
    "BEST_CONFIG",
    "PROVENANCE",
    "SEARCH_SPACE",
    "Categorical",
    "Float",
    "Int",
    "Parameter",
    "TuneResult",
    "Widths",
    "apply_params",
    "default_study_name",
    "require_optuna",
    "space_to_dict",
    "suggest_config",
    "tune",
]
