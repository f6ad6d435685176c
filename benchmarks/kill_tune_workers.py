"""A kill -9 loop over ``flinn tune``: 3 workers share one output folder and one study (on a new
sqlite database, then on the default journal file), and a random subset of them is killed by
SIGKILL, round after round. Then one more worker starts, and the study is read back.

The target (issue 25): no trial is lost (every trial a kill cut short is failed and queued again
with the same parameters, up to the retry limit), none is left "running" after the next start,
and the journal is still readable.

    PYTHONPATH=src python benchmarks/kill_tune_workers.py [--rounds 3] [--seed 0]

The heartbeat runs at 1 s with a 3 s grace here (flinn's defaults: 10 s and 30 s), so that the
loop takes minutes; it prints one line per round and a verdict per storage, and exits 1 on a miss.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import optuna

from flinn.generation import simulate_dataset
from flinn.systems import C1

HEARTBEAT, GRACE = 1, 3
TOML = """epochs = 6
steps_per_epoch = 6
batch_size = 8
window = 8
curriculum = [4]
curriculum_epochs = 1
validation_fraction = 0.25
[model]
alpha_hidden = [8]
beta_hidden = [8]
coupling_hidden = [8]
"""
#: One worker: flinn tune with the short heartbeat (set before the study opens).
WORKER = f"""
import sys
from flinn.training.tuning import storage
storage.HEARTBEAT_SECONDS, storage.GRACE_SECONDS = {HEARTBEAT}, {GRACE}
from flinn.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _worker(args: list[str], log: Path) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    with open(log, "ab") as fh:
        return subprocess.Popen(
            [sys.executable, "-c", WORKER, *args], stdout=fh, stderr=subprocess.STDOUT, env=env
        )


def _round(args: list[str], storage: str, logs: Path, number: int, rng: random.Random) -> str:
    """Start 3 workers together; once trials run, SIGKILL a random non-empty subset."""
    workers = [_worker(args, logs / f"round{number}-w{k}.log") for k in range(3)]
    deadline, running = time.monotonic() + 180.0, 0
    while time.monotonic() < deadline and running < 2:
        time.sleep(0.5)
        with contextlib.suppress(Exception):  # the study may not exist yet
            running = sum(t.state.name == "RUNNING" for t in _study(storage).trials)
    time.sleep(rng.uniform(0.5, 4.0))  # somewhere inside the trials
    doomed = rng.sample(range(3), rng.randint(1, 3))
    for k in doomed:
        workers[k].send_signal(signal.SIGKILL)
    codes = []
    for w in workers:
        try:
            codes.append(w.wait(timeout=300))
        except subprocess.TimeoutExpired:
            w.kill()
            codes.append(w.wait())
    return f"{running} trials running, killed workers {sorted(doomed)}; exit codes {codes}"


def _study(storage: str) -> optuna.Study:
    if "://" in storage:
        backend = optuna.storages.RDBStorage(storage)
    else:
        backend = optuna.storages.JournalStorage(
            optuna.storages.journal.JournalFileBackend(storage)
        )
    return optuna.load_study(study_name="kill", storage=backend)


def _verdict(study: optuna.Study, out: Path, retries: int = 3) -> tuple[bool, str]:
    """Whether no trial is lost and none runs; one line of counts."""
    trials = study.get_trials(deepcopy=False)
    states = [t.state.name for t in trials]
    numbers = [t.number for t in trials]
    repeated = {n for t in trials for n in t.system_attrs.get("retry_history", [])}
    # A failed trial is lost when no later trial repeats it, unless it used up its retries.
    lost = [
        t.number
        for t in trials
        if t.state.name == "FAIL"
        and t.number not in repeated
        and len(t.system_attrs.get("retry_history", [])) < retries
    ]
    no_folder = [
        t.number
        for t in trials
        if t.state.name == "COMPLETE"
        and not (out / "trials" / str(t.number) / "best.safetensors").is_file()
    ]
    counts = {s: states.count(s) for s in sorted(set(states))}
    provenance = json.loads((out / "provenance.json").read_text())["trials"]
    good = (
        "RUNNING" not in counts
        and not lost
        and not no_folder
        and numbers == list(range(len(trials)))
        and provenance["running"] == 0
    )
    line = (
        f"{len(trials)} trials {counts}; lost {lost}; complete without a checkpoint "
        f"{no_folder}; provenance running {provenance['running']}"
    )
    return good, line


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    options = parser.parse_args()
    rng = random.Random(options.seed)
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = root / "c1.npz"
        simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=0).save(data)
        (root / "tiny.toml").write_text(TOML)
        for kind in ("sqlite", "journal"):
            out = root / f"search-{kind}"
            storage = f"sqlite:///{root / 'new.db'}" if kind == "sqlite" else None

            def tune(trials: int, out: Path = out, storage: str | None = storage) -> list[str]:
                args = ["tune", "--data", str(data), "--config", str(root / "tiny.toml")]
                args += ["--study", "kill", "--trials", str(trials), "--device", "cpu"]
                return args + ["--out", str(out)] + (["--storage", storage] if storage else [])

            logs = root / f"logs-{kind}"
            logs.mkdir()
            started = time.monotonic()
            for number in range(options.rounds):
                line = _round(tune(2), storage or str(out / "study.journal"), logs, number, rng)
                print(f"{kind} round {number}: {line}", flush=True)
            time.sleep(GRACE + 1)  # every killed worker's heartbeat is now stale
            final = _worker(tune(1), logs / "final.log")
            code = final.wait(timeout=600)
            errors = [
                line
                for log in sorted(logs.iterdir())
                for line in log.read_text(errors="replace").splitlines()
                if "Traceback" in line or line.startswith("flinn: error")
            ]
            good, line = _verdict(_study(storage or str(out / "study.journal")), out)
            good = good and code == 0 and not errors
            ok &= good
            print(
                f"{kind}: {'ok' if good else 'MISS'}: next start exit {code}; {line}; "
                f"error lines in the logs: {len(errors)} ({time.monotonic() - started:.0f} s)",
                flush=True,
            )
            for e in errors[:5]:
                print(f"  {e}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
