"""The task pool of flinn reproduce: the same outcomes in workers as in this process, a failed
task as one line that stops only what needs it, and workers that end with the parent."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest

from flinn.errors import DataError
from flinn.studies import BUDGETS, StudyContext
from flinn.studies.pool import Task, WorkerSpec, run_tasks


def _numbers(ctx: StudyContext, inputs: dict[str, Any]) -> list[int]:
    ctx.say(f"[{ctx.system.name}] numbers from process {os.getpid()}")
    return list(range(inputs["count"]))


def _total(ctx: StudyContext, inputs: dict[str, Any]) -> int:
    return sum(inputs["numbers"])


def _broken(ctx: StudyContext, inputs: dict[str, Any]) -> int:
    raise DataError("this study's data are\nbad")


def _bug(ctx: StudyContext, inputs: dict[str, Any]) -> int:
    return {}["missing"]


def _after_broken(ctx: StudyContext, inputs: dict[str, Any]) -> int:
    return inputs["broken"] + 1


def _sleeper(ctx: StudyContext, inputs: dict[str, Any]) -> None:
    ctx.say(f"pid {os.getpid()}")
    time.sleep(120)


TASKS = [
    Task("numbers", _numbers),
    Task("broken", _broken, priority=-1),
    Task("bug", _bug),
    Task("total", _total, ("numbers",)),
    Task("after broken", _after_broken, ("broken",)),
]


def _spec(tmp_path: Path) -> WorkerSpec:
    return WorkerSpec("c1", BUDGETS["quick"], tmp_path, "cpu")


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failed_task_is_one_line_and_stops_only_what_needs_it(tmp_path: Path, jobs: int) -> None:
    said: list[str] = []
    out = run_tasks(TASKS, _spec(tmp_path), {"count": 5}, jobs, said.append)
    assert list(out) != [] and set(out) == {t.name for t in TASKS}
    assert out["numbers"].value == [0, 1, 2, 3, 4] and out["total"].value == 10
    assert out["total"].error is None and out["total"].seconds >= 0
    assert out["broken"].error == "DataError: this study's data are bad"
    # Not a FlinnError: where it was raised, for the bug report.
    assert out["bug"].error.startswith("KeyError: 'missing' (at test_pool.py:")
    assert out["after broken"].error == "not run: it needs broken, which failed"
    assert out["after broken"].value is None
    for error in (o.error for o in out.values() if o.error):
        assert "\n" not in error
    # One line as each task starts and ends; the task's own lines reach the parent's log.
    assert "[c1] total: started" in said and "[c1] broken: started" in said
    assert any(line.startswith("[c1] total: done in ") for line in said)
    assert any(line.startswith("[c1] broken: FAILED after ") for line in said)
    assert "[c1] after broken: not run: it needs broken, which failed" in said
    [line] = [s for s in said if "numbers from process" in s]
    assert (int(line.split()[-1]) == os.getpid()) == (jobs == 1)


def test_an_interrupted_parent_stops_its_workers(tmp_path: Path) -> None:
    pids: list[int] = []
    interrupted: list[float] = []

    def say(line: str) -> None:
        if line.startswith("pid "):
            pids.append(int(line.split()[1]))
            interrupted.append(time.monotonic())
            raise KeyboardInterrupt  # as Ctrl-C would, in the parent's loop

    with pytest.raises(KeyboardInterrupt):
        run_tasks([Task("sleeper", _sleeper)], _spec(tmp_path), {}, 2, say)
    assert time.monotonic() - interrupted[0] < 30  # not the sleeper's two minutes
    [pid] = pids
    with pytest.raises(ProcessLookupError):  # terminated and reaped
        os.kill(pid, 0)


def test_a_task_listed_before_what_it_needs_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="list those first"):
        run_tasks([Task("total", _total, ("numbers",))], _spec(tmp_path), {}, 1, print)
