"""The data-only peers of ``flinn control``: fitted on the run's own training data, or a note.

``sindyc-fl`` (:mod:`flinn.evaluation.peers.sindyc_control`) needs the data the learned model
trained on, found as ``flinn evaluate --baselines`` finds it (the run folder's
``source.json``, else its ``data.npz``), and pysindy. Where either is missing, or the fit
fails, the benchmark runs without it and says why in one line.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..data import Dataset
from ..errors import FlinnError
from ..training.run_folder import RunFolder
from .peers.sindyc_control import fit_control_model

__all__ = ["ControlPeers", "control_peers"]

#: The registry name of the one peer (the key of its rows in the benchmark's results).
SINDYC_FL = "sindyc-fl"


@dataclass(frozen=True)
class ControlPeers:
    """What the peers add to a benchmark.

    Attributes:
        models: name -> the identified model (for ``run_control_benchmark(peer_models=)``).
        notes: one line per peer left out, and why.
        fits: name -> the fit's JSON-ready record (data file, setting, pruned inputs, s).
    """

    models: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    fits: dict[str, dict[str, Any]] = field(default_factory=dict)


def control_peers(
    run: str | Path,
    n: int,
    outputs: Sequence[int],
    log: Callable[[str], None] | None = None,
) -> ControlPeers:
    """``sindyc-fl`` fitted on the training data of the run folder ``run``, or a note.

    Args:
        run: the ``--model`` argument (a run folder; a bare checkpoint names no data).
        n: the plant's state dimension (data of another dimension are refused with a note).
        outputs: the benchmark's output states, one per input.
        log: called with one line before the fit.
    """
    path = Path(run)
    data = None
    try:
        data = RunFolder(path).training_data() if path.is_dir() else None
    except FlinnError as exc:
        return ControlPeers(notes=[f"{SINDYC_FL} skipped: {exc}"])
    if data is None:
        return ControlPeers(
            notes=[f"{SINDYC_FL} skipped: {path} names no training data (give a run folder)"]
        )
    try:
        train = Dataset.load(data)
        if train.n != n or train.m != len(outputs):
            raise FlinnError(
                f"{data} has {train.n} states and {train.m} inputs, the plant {n} and "
                f"{len(outputs)}"
            )
        if log is not None:
            log(f"{SINDYC_FL}: fitting SINDYc on {train.num_trajectories} trajectories of {data}")
        fit = fit_control_model(train, outputs=outputs)
    except FlinnError as exc:  # MissingExtra (no pysindy) among them
        return ControlPeers(notes=[f"{SINDYC_FL} skipped: {exc}"])
    record = {"data": str(data), **fit.describe()}
    return ControlPeers(models={SINDYC_FL: fit.system}, fits={SINDYC_FL: record})
