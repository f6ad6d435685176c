"""What a search may use: an output folder that is new, empty or its own, and a study of the
same data and the same base configuration (else its trials' scores cannot be compared)."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..._version import __version__
from ...atomic import temporary_files
from ...data import Dataset
from ...errors import ArgumentError
from ..config import TrainConfig
from ..problem import dataset_fingerprint
from .space import Parameter, space_to_dict, unsearched_fields
from .storage import JOURNAL

__all__ = ["BEST_CONFIG", "DATA", "PROVENANCE", "TRIALS", "check_out", "claim", "keep_simulated"]

#: Files of the output folder.
PROVENANCE = "provenance.json"
BEST_CONFIG = "best_config.toml"
DATA = "data.npz"
TRIALS = "trials"

#: What an output folder may hold before provenance.json exists (a concurrent first start).
_TUNE_FILES = frozenset({PROVENANCE, BEST_CONFIG, JOURNAL, JOURNAL + ".lock", DATA, TRIALS})
#: The lock file of one worker number (:func:`~flinn.training.lock.worker_slot`), the copy
#: of a journal that a crash tore (:func:`~flinn.training.tuning.journal.repair_journal`), and
#: the journal lock's name while Optuna releases it (left behind by a kill at that moment).
_TUNE_PATTERNS = re.compile(
    r"\.worker-[0-9]+\.lock|" + re.escape(JOURNAL) + r"(\.torn-[0-9-]+|\.lock[0-9a-f-]+\.rename)"
)
#: How many changed fields a refusal names.
_SHOWN = 3


def claim(
    study: Any,
    fingerprint: str,
    space: Mapping[str, Parameter],
    base: TrainConfig,
    where: str,
) -> None:
    """Record the data, the search space and the base configuration in a new study; refuse a
    study of other data, or one whose trials shared another base configuration (another
    ``--epochs``, say: 1-epoch and 5-epoch scores cannot be ranked together)."""
    attrs = study.user_attrs
    shared = _json(unsearched_fields(base, space))
    recorded = attrs.get("data_fingerprint")
    if recorded is None:
        study.set_user_attr("data_fingerprint", fingerprint)
        study.set_user_attr("search_space", space_to_dict(space))
        study.set_user_attr("flinn_version", __version__)
    elif recorded != fingerprint:
        raise ArgumentError(
            f"study {study.study_name!r} in {where} was searched on other data (fingerprint "
            f"{str(recorded)[:12]}..., these data {fingerprint[:12]}...): give another --study"
        )
    before = attrs.get("base_config")
    if not isinstance(before, dict):  # a new study, or one an older flinn began
        study.set_user_attr("base_config", shared)
        return
    # A field only one side knows is one another flinn version added: not a change.
    changed = [key for key in sorted(set(before) & set(shared)) if before[key] != shared[key]]
    if changed:
        shown = ", ".join(
            f"{key} = {_show(before[key])} there, {_show(shared[key])} here"
            for key in changed[:_SHOWN]
        )
        more = f" and {len(changed) - _SHOWN} more" if len(changed) > _SHOWN else ""
        raise ArgumentError(
            f"study {study.study_name!r} in {where} was searched with another base "
            f"configuration ({shown}{more}), so its scores would not compare with these: give "
            "the same settings, or another --study"
        )


def check_out(out: Path, study: str, where: str) -> None:
    """The output folder must be new, empty, or this study's (flinn never writes into a
    folder of yours, nor mixes two studies' trials in one folder)."""
    if not out.exists():
        for parent in out.parents:
            if parent.is_dir():
                break
            if parent.exists():
                raise ArgumentError(f"--out {out}: {parent} is a file, not a folder")
        return
    if not out.is_dir():
        raise ArgumentError(f"--out {out} is a file: give a folder")
    provenance = out / PROVENANCE
    if provenance.is_file():
        try:
            recorded = json.loads(provenance.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            raise ArgumentError(
                f"{provenance} is not readable JSON: choose another --out"
            ) from None
        if not isinstance(recorded, dict):
            recorded = {}
        if (recorded.get("study"), recorded.get("storage")) != (study, where):
            raise ArgumentError(
                f"{out} holds the search of study {recorded.get('study')!r} in "
                f"{recorded.get('storage')}: continue it with the same --study and --storage, "
                "or choose another --out"
            )
        return
    temporary = {p.name for p in temporary_files(out)}
    extra = sorted(
        p.name
        for p in out.iterdir()
        if p.name not in _TUNE_FILES | temporary and not _TUNE_PATTERNS.fullmatch(p.name)
    )
    if extra:
        shown = ", ".join(extra[:3]) + (", ..." if len(extra) > 3 else "")
        raise ArgumentError(
            f"{out} is not empty and not a flinn tune folder ({shown}): choose a new or empty "
            "folder for --out"
        )


def keep_simulated(dataset: Dataset, out: Path) -> Path:
    """Save simulated data as ``<out>/data.npz`` (once: a later call must simulate the same)."""
    path = (out / DATA).resolve()
    if path.is_file():
        if dataset_fingerprint(Dataset.load(path)) != dataset_fingerprint(dataset):
            raise ArgumentError(
                f"{path} holds other data than this call simulates (another system or "
                "seed?): choose another --out"
            )
        return path
    dataset.save(path)
    return path


def _json(value: Any) -> Any:
    """``value`` as it reads back from a storage (tuples become lists)."""
    return json.loads(json.dumps(value))


def _show(value: Any) -> str:
    return "unset" if value is None else json.dumps(value)
