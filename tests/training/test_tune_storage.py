"""The study storage of ``flinn tune`` survives crashes and crowds: workers that start together
on a new database or folder, a journal torn by a crash, a worker killed in a trial, and a study
continued with another budget."""

from __future__ import annotations

import json
import multiprocessing
import time
from pathlib import Path

import pytest
import torch

from flinn.errors import ArgumentError
from flinn.generation import simulate_dataset
from flinn.models import ModelConfig
from flinn.systems import C1
from flinn.training import TrainConfig
from flinn.training.tuning import Float, tune
from flinn.training.tuning import storage as tune_storage

optuna = pytest.importorskip("optuna")
from flinn.training.tuning.journal import (  # noqa: E402  (needs optuna)
    HEARTBEAT_ATTR,
    CrashSafeJournalFile,
    repair_journal,
)

TINY = TrainConfig(
    epochs=2,
    steps_per_epoch=2,
    batch_size=8,
    window=8,
    curriculum=(4,),
    curriculum_epochs=1,
    validation_fraction=0.25,
    model=ModelConfig(alpha_hidden=(8,), beta_hidden=(8,), coupling_hidden=(8,)),
)
SPACE = {"learning_rate": Float(1e-3, 1e-2, log=True)}
# The tests play a worker by hand (ask, tell) on storages that have a heartbeat.
pytestmark = pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed to be used")


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def c1_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "c1.npz"
    simulate_dataset(C1(), trajectories=4, duration=0.1, rate=200.0, seed=0).save(path)
    return path


def _journal_with_trials(path: Path, trials: int = 2) -> None:
    """A journal file of one study with ``trials`` complete trials, written by Optuna."""
    storage = optuna.storages.JournalStorage(CrashSafeJournalFile(str(path)))
    study = optuna.create_study(study_name="s", storage=storage)
    for k in range(trials):
        trial = study.ask()
        trial.suggest_float("x", 0.0, 1.0)
        study.tell(trial, float(k))


def _records(path: Path) -> list[dict]:
    text = path.read_bytes()
    assert text.endswith(b"\n")
    return [json.loads(line) for line in text.splitlines()]


def _open(path: Path, say: list[str] | None = None):  # noqa: ANN202
    lines = [] if say is None else say
    with tune_storage.quiet(optuna):
        return tune_storage.open_study(optuna, "s", str(path), path.parent, None, lines.append)


# -- a torn journal ------------------------------------------------------------------------------


def test_a_torn_last_record_is_cut_with_a_backup_and_the_study_reads(tmp_path: Path) -> None:
    path = tmp_path / "study.journal"
    _journal_with_trials(path)
    whole = path.read_bytes()
    path.write_bytes(whole[:-37])  # a write torn by a crash
    lines: list[str] = []
    study = _open(path, lines)
    assert len(lines) == 1 and "torn by a crash" in lines[0], lines
    backups = list(tmp_path.glob("study.journal.torn-*"))
    assert len(backups) == 1 and backups[0].read_bytes() == whole[:-37]  # the original bytes
    kept = whole[:-37]
    # Only the torn line went (then Optuna's own record of this start follows).
    assert path.read_bytes().startswith(kept[: kept.rfind(b"\n") + 1])
    # The study reads, and the next record starts on a line of its own.
    trial = study.ask()
    trial.suggest_float("x", 0.0, 1.0)
    study.tell(trial, 5.0)
    assert all(isinstance(r, dict) for r in _records(path))
    assert len(_open(path).trials) == 3


def test_a_record_glued_onto_a_torn_line_is_split_out(tmp_path: Path) -> None:
    """What flinn before the fix wrote: the next record appended to the torn line."""
    path = tmp_path / "study.journal"
    _journal_with_trials(path)
    whole = path.read_bytes()
    lines = whole.splitlines(keepends=True)
    # The torn last record, a whole one glued onto it, and a later one on its own line.
    glued = whole[:-37] + lines[-1] + lines[-1]
    path.write_bytes(glued)
    with pytest.raises(json.JSONDecodeError):  # what Optuna alone makes of it
        list(optuna.storages.journal.JournalFileBackend(str(path)).read_logs(0))
    note = repair_journal(path)
    assert note is not None and "glued" in note
    assert [r["op_code"] for r in _records(path)][-1] == json.loads(lines[-1])["op_code"]
    assert [p.read_bytes() for p in tmp_path.glob("study.journal.torn-*")] == [glued]


def test_damage_that_cannot_be_a_torn_write_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "study.journal"
    _journal_with_trials(path)
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join([lines[0], b"garbage\n", *lines[1:]]))
    before = path.read_bytes()
    with pytest.raises(ArgumentError, match="damaged at line 2") as info:
        _open(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)
    assert path.read_bytes() == before and not list(tmp_path.glob("*.torn-*"))


def test_an_append_never_lands_on_a_line_another_worker_tore(tmp_path: Path) -> None:
    path = tmp_path / "study.journal"
    _journal_with_trials(path, trials=1)
    study = _open(path)  # a worker that is already running
    path.write_bytes(path.read_bytes() + b'{"op_code":5,"worker_id":"dead","tri')  # a crash
    warnings: list[str] = []
    study._storage._backend._flinn_say = warnings.append
    trial = study.ask()
    trial.suggest_float("x", 0.0, 1.0)
    study.tell(trial, 1.0)
    assert all(isinstance(r, dict) for r in _records(path))
    assert len(warnings) == 1 and "torn" in warnings[0]
    assert len(_open(path).trials) == 2


# -- a dead worker's trial -----------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["journal", "sqlite"])
def test_a_trial_without_heartbeat_is_failed_and_queued_again_at_the_next_start(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(tune_storage, "HEARTBEAT_SECONDS", 1)
    monkeypatch.setattr(tune_storage, "GRACE_SECONDS", 1)
    where = tmp_path / "study.journal" if kind == "journal" else f"sqlite:///{tmp_path}/s.db"

    def start():  # noqa: ANN202
        with tune_storage.quiet(optuna):
            return tune_storage.open_study(optuna, "s", str(where), tmp_path, None, print)

    study = start()
    trial = study.ask()  # a worker takes a trial ...
    trial.suggest_float("x", 0.0, 1.0)
    study._storage.record_heartbeat(trial._trial_id)  # ... beats once, and is killed
    assert start().trials[0].state == optuna.trial.TrialState.RUNNING  # within the grace
    time.sleep(2.5)
    trials = start().trials  # the next start
    assert [t.state.name for t in trials] == ["FAIL", "WAITING"]
    assert trials[1].params == trials[0].params
    assert trials[1].system_attrs["failed_trial"] == 0


def test_the_journal_heartbeat_stamps_a_running_trial(tmp_path: Path) -> None:
    study = _open(tmp_path / "study.journal")
    trial = study.ask()
    study._storage.record_heartbeat(trial._trial_id)
    stamp = study._storage.get_trial(trial._trial_id).system_attrs[HEARTBEAT_ATTR]
    assert abs(stamp - time.time()) < 5.0
    study.tell(trial, 1.0)
    study._storage.record_heartbeat(trial._trial_id)  # a late beat after the end: ignored


# -- workers that start together -----------------------------------------------------------------


def _open_together(url: str, out: str, barrier, queue) -> None:  # noqa: ANN001
    """One worker's start: the study on a new database and a slot in a new shared folder."""
    from flinn.training.lock import worker_slot

    barrier.wait()
    try:
        with tune_storage.quiet(optuna):
            tune_storage.open_study(optuna, "s", url, Path(out), None, lambda m: None)
        Path(out).mkdir(parents=True, exist_ok=True)
        with worker_slot(Path(out)) as k:
            queue.put(f"worker {k}")
            time.sleep(0.5)
    except Exception as exc:  # noqa: BLE001  (reported to the test)
        queue.put(f"{type(exc).__name__}: {exc}")


def test_workers_started_together_share_a_new_database_and_folder(tmp_path: Path) -> None:
    context = multiprocessing.get_context("fork")
    for attempt in range(2):
        url, out = f"sqlite:///{tmp_path}/new-{attempt}.db", str(tmp_path / f"out-{attempt}")
        barrier, queue = context.Barrier(3), context.Queue()
        workers = [
            context.Process(target=_open_together, args=(url, out, barrier, queue))
            for _ in range(3)
        ]
        for w in workers:
            w.start()
        for w in workers:
            w.join(120)
        answers = sorted(queue.get(timeout=5) for _ in workers)
        # (Their numbers depend on who is still in the folder when the next one arrives.)
        assert all(a.startswith("worker ") for a in answers), answers


# -- a study continued with another budget ---------------------------------------------------------


def test_a_study_continued_with_other_epochs_is_refused(c1_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "search"
    tune(1, out, data=c1_file, config=TINY, space=SPACE, device="cpu", log=lambda m: None)
    kept = ("provenance.json", "best_config.toml")  # (the journal gets Optuna's open record)
    before = {name: (out / name).read_bytes() for name in kept}
    with pytest.raises(ArgumentError, match="epochs = 2 there, 5 here") as info:
        tune(1, out, data=c1_file, config=TINY.replace(epochs=5), space=SPACE, log=lambda m: 0)
    assert "\n" not in str(info.value) and "another --study" in str(info.value)
    assert {name: (out / name).read_bytes() for name in kept} == before
    # A searched field may differ (it is what the search draws), and the same base continues.
    result = tune(1, out, data=c1_file, config=TINY, space=SPACE, device="cpu", log=print)
    assert (result.ran, result.complete) == (1, 2)


def test_a_default_storage_error_names_the_journal(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    def broken(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise OSError("disk on fire")

    monkeypatch.setattr(optuna, "create_study", broken)
    with pytest.raises(ArgumentError) as info, tune_storage.quiet(optuna):
        tune_storage.open_study(optuna, "s", None, tmp_path, None, print)  # the default
    assert f"journal file {(tmp_path / 'study.journal').resolve()}: disk on fire" in str(info.value)
