"""The layout of a training run folder, so every part of flinn names files the same way.

Also what keeps a run folder sound: a new run only goes into an empty folder, one process
at a time writes it (:mod:`~flinn.training.lock`), every write that fails (a full disk, a
file-size limit) is one clear error, and what it reads back is checked, since anyone can
edit the files.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, overload

from safetensors import SafetensorError

from ..atomic import atomic_write_text, remove_orphan_temporaries, temporary_files
from ..errors import RunFolderError
from ..output_paths import RUN_FILE_NAMES
from .lock import LOCK_NAME, assert_unlocked, hold_run_lock

__all__ = ["CONTROL_FOLDER", "CONTROL_RECORD", "RunFolder", "finite_json", "new_run_path"]

#: The run's control model (:mod:`flinn.evaluation.control_model`): this sub-folder, and
#: inside it the record that names its checkpoint (written last: no record, no control model).
CONTROL_FOLDER = "control"
CONTROL_RECORD = "control.json"

#: Largest summary.json / source.json flinn reads back (they are a few hundred bytes).
MAX_JSON_BYTES = 1 << 20

#: What a run writes when it starts, before its first epoch is saved: a run from a given
#: model also saves that start as its best checkpoint (``best.safetensors`` with no epoch in
#: the log is always that one: an epoch logs its row before it saves a checkpoint).
_FIRST_FILES = frozenset({"config.toml", "metrics.jsonl", "summary.json", "best.safetensors"})
#: What a run may find in its folder before it starts: the files flinn writes for it first
#: (the lock, source.json, the data, the start, the prior); every other name of a run's.
_RUN_INPUTS = RUN_FILE_NAMES - _FIRST_FILES - {"last.safetensors"}
#: The outcomes of a run stopped from outside (killed: still "running"; Ctrl-C).
_STOPPED_FROM_OUTSIDE = (None, "running", "interrupted")


def new_run_path(root: str | Path = "runs", prefix: str = "train") -> Path:
    """A fresh, dated folder name under ``root`` (not created)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(root) / f"{prefix}-{stamp}"
    k = 1
    while path.exists():
        k += 1
        path = Path(root) / f"{prefix}-{stamp}-{k}"
    return path


def finite_json(payload: Any, indent: int | None = None) -> str:
    """``json.dumps`` that always gives valid JSON: NaN and infinities become ``null``."""
    return json.dumps(_finite(payload), indent=indent, allow_nan=False)


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


class _RunFile:
    """A file of a run folder: ``folder.<attribute>`` is the path ``folder.root / name``."""

    def __init__(self, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, folder: None, owner: type | None = None) -> _RunFile: ...

    @overload
    def __get__(self, folder: RunFolder, owner: type | None = None) -> Path: ...

    def __get__(self, folder: RunFolder | None, owner: type | None = None) -> Path | _RunFile:
        return self if folder is None else folder.root / self.name


@dataclass(frozen=True)
class RunFolder:
    """Paths inside a run folder, and its safe use.

    ``config.toml``: the resolved configuration; ``metrics.jsonl``: one JSON line per epoch;
    ``best.safetensors`` / ``last.safetensors``: checkpoints; ``summary.json``: the outcome;
    ``source.json``: where the data came from; ``data.npz``: the training data when flinn
    simulated or combined it; ``control-data.npz``: the control model's, where a built-in
    system's default set is not the paper's (:func:`~flinn.training.recipes.default_training_set`);
    ``zero_input.npz``: stage 1's data (two-stage);
    ``init.safetensors``: the model a fine-tuning run started from; ``prior.py``: the
    prior fitted to the run's data (``--prior sindyc``); ``.lock``: the lock.
    """

    root: Path

    config = _RunFile("config.toml")
    metrics = _RunFile("metrics.jsonl")
    best = _RunFile("best.safetensors")
    last = _RunFile("last.safetensors")
    summary = _RunFile("summary.json")
    data = _RunFile("data.npz")
    control_data = _RunFile("control-data.npz")
    source = _RunFile("source.json")
    zero_input = _RunFile("zero_input.npz")
    init = _RunFile("init.safetensors")
    prior = _RunFile("prior.py")

    # -- starting a run ------------------------------------------------------------------------

    def check_new(self, allow_inputs: bool = True) -> None:
        """Raise RunFolderError unless a new run may use this folder: it does not exist yet
        (and does not lie under a file), or it is an empty folder that nobody is using.

        ``allow_inputs``: also accept the files a run writes first (``source.json``,
        ``data.npz``, ``zero_input.npz``), as :func:`~flinn.training.train` must when the CLI
        has written them.
        """
        root = self.root
        if root.is_dir():
            assert_unlocked(root)
            self._check_contents(allow_inputs)
        elif root.exists() or root.is_symlink():
            raise RunFolderError(f"{root} is a file, not a run folder: choose another --out")
        else:
            for parent in root.parents:
                if parent.is_dir():
                    break
                if parent.exists() or parent.is_symlink():
                    raise RunFolderError(
                        f"{root} cannot be a run folder: {parent} is a file, not a folder"
                    )

    def stopped_before_first_epoch(self) -> bool:
        """Whether the folder holds a run flinn began that was killed or interrupted before
        it saved an epoch: its lock, its source or configuration, nothing but the files flinn
        writes first, no checkpoint, no epoch in the log. Such a run has nothing to lose, so
        a new run (or ``--resume``) may start it again."""
        root = self.root
        if not root.is_dir():
            return False
        names = {p.name for p in root.iterdir()} - {p.name for p in temporary_files(root)}
        if LOCK_NAME not in names or not names & {self.source.name, self.config.name}:
            return False
        if names - _RUN_INPUTS - _FIRST_FILES:
            return False
        rows, _ = self._metrics_rows()
        try:
            stopped = self.read_summary().get("stopped")
        except RunFolderError:
            return False
        return not rows and stopped in _STOPPED_FROM_OUTSIDE

    def _check_contents(self, allow_inputs: bool) -> None:
        root = self.root
        if self.last.exists():
            raise RunFolderError(
                f"{root} already holds a training run: use --resume {root} or another --out"
            )
        if self.stopped_before_first_epoch():
            return
        names = {p.name for p in root.iterdir()} - {p.name for p in temporary_files(root)}
        extra = sorted(names - (_RUN_INPUTS if allow_inputs else {LOCK_NAME}))
        if not extra:
            return
        if (root / LOCK_NAME).exists() and self.metrics.exists():  # what every run writes
            raise RunFolderError(
                f"{root} holds a flinn run that saved no checkpoint, so there is nothing to "
                "resume: delete it or choose another --out"
            )
        shown = ", ".join(extra[:3]) + (", ..." if len(extra) > 3 else "")
        raise RunFolderError(
            f"{root} is not empty and not a flinn run ({shown}): refusing to overwrite its "
            "files; choose a new or empty folder for --out"
        )

    @contextmanager
    def hold(self, *, new: bool, allow_inputs: bool = True) -> Iterator[RunFolder]:
        """Lock the folder for the block (creating it when ``new``) and tidy it up.

        A new run's folder is checked with :meth:`check_new` before and again once locked,
        since another process may have started in it meanwhile. Temporary files that a
        killed process left behind are removed.
        """
        if new:
            self.check_new(allow_inputs)
            with self.writing(self.root):
                self.root.mkdir(parents=True, exist_ok=True)
        elif not self.root.is_dir():
            raise RunFolderError(f"{self.root} is not a run folder")
        with hold_run_lock(self.root):
            if new:
                self._check_contents(allow_inputs)
                if not allow_inputs and self.stopped_before_first_epoch():
                    self._clear_first_files()
            remove_orphan_temporaries(self.root)
            yield self

    def _clear_first_files(self) -> None:
        """Remove what a run stopped before its first epoch wrote (the lock is held), so a
        new start finds no file of the old one (its data, say, when the new one has others)."""
        for name in (_RUN_INPUTS | _FIRST_FILES) - {LOCK_NAME}:
            with self.writing(self.root / name):
                (self.root / name).unlink(missing_ok=True)

    @contextmanager
    def writing(self, path: Path) -> Iterator[None]:
        """Turn a failed write (full disk, file-size limit, read-only folder) into one line."""
        try:
            yield
        except (OSError, SafetensorError) as exc:
            # safetensors reports a failed write as "I/O error: File too large (os error 27)".
            reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
            raise RunFolderError(
                f"cannot write {path}: {reason} (free some space or choose another --out; a "
                f"run that saved a checkpoint continues with --resume {self.root})"
            ) from None

    # -- files ---------------------------------------------------------------------------------

    def write(self, path: Path, write: Callable[[Path], Any]) -> None:
        """``write(path)`` with failures as RunFolderError."""
        with self.writing(path):
            write(path)

    def write_json(self, path: Path, payload: dict[str, Any]) -> None:
        """Write ``payload`` as valid JSON (non-finite numbers as null), atomically."""
        with self.writing(path):
            atomic_write_text(path, finite_json(payload, indent=2) + "\n")

    def write_summary(self, summary: dict[str, Any]) -> None:
        self.write_json(self.summary, summary)

    def write_summary_best_effort(self, summary: dict[str, Any]) -> None:
        """Try hard to record an outcome after a failure, never raise: when the disk is full
        the atomic write's temporary file may not fit, so fall back to writing in place."""
        text = finite_json(summary, indent=2) + "\n"
        try:
            atomic_write_text(self.summary, text)
        except OSError:
            try:
                with open(self.summary, "w", encoding="utf-8") as fh:
                    fh.write(text)
            except OSError:
                pass

    def read_json(self, path: Path) -> dict[str, Any]:
        """A JSON object file of this folder ({} when absent); RunFolderError if damaged."""
        if not path.is_file():
            return {}
        try:
            if path.stat().st_size > MAX_JSON_BYTES:
                raise RunFolderError(
                    f"{path} is larger than {MAX_JSON_BYTES} bytes: not a file flinn wrote"
                )
            payload = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise RunFolderError(f"{path} is not readable JSON: {exc}") from None
        if not isinstance(payload, dict):
            raise RunFolderError(f"{path} must hold a JSON object, not {type(payload).__name__}")
        return payload

    def read_summary(self) -> dict[str, Any]:
        """summary.json, checked: its known numbers are numbers (or null)."""
        keys = ("initial_validation_error", "best_validation_error", "seconds")
        return self._read_checked(self.summary, keys, _is_number, "a number or null")

    def read_source(self) -> dict[str, str]:
        """source.json, checked: ``data``, ``control_data``, ``system``, ``init`` and
        ``control_plant`` are strings when present."""
        keys = ("data", "control_data", "system", "init", "control_plant")
        return self._read_checked(self.source, keys, _is_name, "a file name or system name")

    def _read_checked(
        self, path: Path, keys: tuple[str, ...], valid: Callable[[Any], bool], expected: str
    ) -> dict[str, Any]:
        """The JSON object in ``path``; each of ``keys`` that it holds and is not null must be
        ``valid`` (else a RunFolderError: ``<path>: <key> must be <expected>``)."""
        payload = self.read_json(path)
        for key in keys:
            value = payload.get(key)
            if value is not None and not valid(value):
                raise RunFolderError(f"{path}: {key} must be {expected}")
        return payload

    def training_data(self) -> Path | None:
        """The data file the run trained on, as ``source.json`` names it (relative to the
        folder where flinn wrote it there), else the folder's own data.npz (a reproduction's
        main run keeps its data there); None where neither says, or the file has moved."""
        recorded = self.read_source().get("data") if self.source.is_file() else None
        if not recorded:
            return self.data if self.data.is_file() else None
        path = Path(recorded)
        path = path if path.is_absolute() else self.root / path
        return path if path.is_file() else None

    def control_training_data(self) -> Path | None:
        """The data the run's control model trains on: ``control-data.npz`` where
        ``source.json`` names it (a built-in system's default run whose predictor's set is
        not the paper's), else :meth:`training_data`; None where that file has moved."""
        recorded = self.read_source().get("control_data") if self.source.is_file() else None
        if not recorded:
            return self.training_data()
        return self.control_data if self.control_data.is_file() else None

    def read_metrics(self) -> list[dict[str, Any]]:
        """The rows of metrics.jsonl; RunFolderError names a damaged line."""
        rows, damaged = self._metrics_rows()
        if damaged is not None:
            raise RunFolderError(f"{self.metrics} is damaged at line {damaged}")
        return rows

    def _metrics_rows(self) -> tuple[list[dict[str, Any]], int | None]:
        """The rows up to the first damaged line, and that line's number (None: none)."""
        if not self.metrics.is_file():
            return [], None
        try:
            lines = self.metrics.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError):
            return [], 1
        rows = []
        for number, line in enumerate(lines, start=1):
            if not line:
                continue
            try:
                row = json.loads(line)
            except (json.JSONDecodeError, RecursionError):
                return rows, number
            if not isinstance(row, dict):
                return rows, number
            rows.append(row)
        return rows, None

    def repair_metrics(self, epochs: int, last_row: dict[str, Any] | None) -> list[str]:
        """Make metrics.jsonl hold exactly epochs ``0 .. epochs - 1``, the epochs the last
        checkpoint has seen, and return what could not be recovered (as messages).

        Rows past the checkpoint go (those epochs run again); a row the log lost when the
        process died after saving the checkpoint comes back from the checkpoint
        (``last_row``); a damaged tail is cut.
        """
        rows, _ = self._metrics_rows()
        good = []
        for row in rows:
            if row.get("epoch") != len(good) or len(good) == epochs:
                break
            good.append(row)
        if len(good) == epochs - 1 and last_row is not None and last_row.get("epoch") == epochs - 1:
            good.append(last_row)
        notes = []
        if len(good) < epochs:
            notes.append(
                f"{self.metrics} lacks epochs {len(good)}..{epochs - 1}: their rows are lost "
                "(training resumes where the checkpoint stopped)"
            )
        self._write_rows(good)
        return notes

    def start_metrics(self) -> None:
        self._write_rows([])

    def _write_rows(self, rows: list[dict[str, Any]]) -> None:
        with self.writing(self.metrics):
            atomic_write_text(self.metrics, "".join(finite_json(r) + "\n" for r in rows))

    def append_metrics(self, row: dict[str, Any]) -> None:
        line = finite_json(row) + "\n"
        with self.writing(self.metrics), open(self.metrics, "a", encoding="utf-8") as fh:
            fh.write(line)
            fh.flush()


def _is_name(value: Any) -> bool:
    """A file or system name as source.json records it: a string of 1 to 4095 characters."""
    return isinstance(value, str) and 0 < len(value) < 4096


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
