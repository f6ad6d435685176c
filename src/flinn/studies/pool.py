"""A reproduction's studies as a graph of tasks, run one after another in this process or side by
side in worker processes (spawn, one torch thread each unless told otherwise).

Each task is a module-level function ``run(ctx, inputs) -> value`` (so that a worker can unpickle
it) that reads only ``inputs``: the shared inputs and the values of the tasks it ``needs``. A
task starts as soon as those are done; one that fails ends with a one-line error, the tasks that
need it are not run, and every other task still runs. Ctrl-C (or SIGTERM) stops the workers.
"""

from __future__ import annotations

import multiprocessing
import queue as queue_module
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import FlinnError
from ..evaluation.metrics import ErrorCurve
from ..systems import get_system
from .context import Budget, StudyContext

__all__ = ["Outcome", "Task", "WorkerSpec", "run_tasks"]

Say = Callable[[str], None]


@dataclass(frozen=True)
class Task:
    """One step of a reproduction.

    Attributes:
        name: its label in the progress lines and in errors.
        run: a module-level function ``run(ctx, inputs) -> value``; ``inputs`` holds the shared
            inputs and, under each name of ``needs``, that task's value. The value must pickle.
        needs: the tasks whose values it reads (earlier in the task list).
        priority: among the tasks ready at once, the lower starts first in worker processes
            (in this process the tasks run in list order).
    """

    name: str
    run: Callable[[StudyContext, dict[str, Any]], Any]
    needs: tuple[str, ...] = ()
    priority: int = 0


@dataclass(frozen=True)
class Outcome:
    """What a task left: its value or its error, its figures and error curves, its seconds.

    Attributes:
        value: the task's return value (None where it failed).
        error: None, or why it failed (one line).
        seconds: its wall time (0 where it did not run).
        cpu_seconds: the CPU time of its process while it ran (user + system, its worker's
            or, in this process, this one's).
        figures: the figures it recorded (``StudyContext.figures``).
        curves: the error curves it recorded (``StudyContext.curves``).
    """

    value: Any = None
    error: str | None = None
    seconds: float = 0.0
    figures: dict[str, str] = field(default_factory=dict)
    curves: dict[str, ErrorCurve] = field(default_factory=dict)
    cpu_seconds: float = 0.0


@dataclass(frozen=True)
class WorkerSpec:
    """What each task's :class:`StudyContext` is built from (in a worker, from scratch).

    Attributes:
        system: a name :func:`~flinn.systems.get_system` takes.
        budget, out, device: the context's.
        threads: torch threads in each worker process.
    """

    system: str
    budget: Budget
    out: Path
    device: str
    threads: int = 1

    def context(self, say: Say, progress: bool) -> StudyContext:
        """A fresh context for one task."""
        return StudyContext(
            get_system(self.system), self.budget, self.out, say, self.device, progress
        )


def run_tasks(
    tasks: Sequence[Task], spec: WorkerSpec, shared: Mapping[str, Any], jobs: int, say: Say
) -> dict[str, Outcome]:
    """Run ``tasks`` (``jobs`` at once; 1: in this process, in list order); returns each
    task's outcome by name. Prints one line as each task starts and ends, with its seconds."""
    known: set[str] = set()
    for task in tasks:
        if not set(task.needs) <= known:
            raise ValueError(f"task {task.name!r} needs {task.needs}: list those first")
        known.add(task.name)
    if jobs <= 1:
        return _run_here(tasks, spec, shared, say)
    return _run_in_workers(tasks, spec, shared, min(jobs, len(tasks)), say)


def _run_here(
    tasks: Sequence[Task], spec: WorkerSpec, shared: Mapping[str, Any], say: Say
) -> dict[str, Outcome]:
    """Every task in this process, in list order."""
    outcomes: dict[str, Outcome] = {}
    for task in tasks:
        if _skip(task, outcomes, spec, say):
            continue
        _say_started(spec, task, say)
        ctx = spec.context(say, progress=True)
        outcomes[task.name] = _run(task, ctx, _inputs(task, shared, outcomes))
        _say_ended(spec, task, outcomes[task.name], say)
    return outcomes


def _run_in_workers(
    tasks: Sequence[Task], spec: WorkerSpec, shared: Mapping[str, Any], jobs: int, say: Say
) -> dict[str, Outcome]:
    """Every task in ``jobs`` worker processes, each as soon as its needs are done."""
    spawn = multiprocessing.get_context("spawn")
    lines = spawn.Queue()
    pool = ProcessPoolExecutor(
        jobs, mp_context=spawn, initializer=_start_worker, initargs=(lines, spec.threads)
    )
    outcomes: dict[str, Outcome] = {}
    waiting: list[Task] = list(tasks)
    running: dict[Future[Outcome], Task] = {}
    try:
        with _sigterm_as_interrupt():
            while waiting or running:
                for task in [t for t in waiting if _skip(t, outcomes, spec, say)]:
                    waiting.remove(task)
                ready = sorted(
                    (t for t in waiting if all(n in outcomes for n in t.needs)),
                    key=lambda t: t.priority,
                )
                for task in ready[: jobs - len(running)]:
                    waiting.remove(task)
                    _say_started(spec, task, say)
                    inputs = _inputs(task, shared, outcomes)
                    try:
                        running[pool.submit(_run_in_worker, task, spec, inputs)] = task
                    except BrokenProcessPool as exc:  # a worker died: no task can start
                        outcomes[task.name] = Outcome(error=f"not run: {exc}")
                        _say_ended(spec, task, outcomes[task.name], say)
                done, _ = wait(running, timeout=0.2, return_when=FIRST_COMPLETED)
                _forward(lines, say)
                for future in done:
                    task = running.pop(future)
                    outcomes[task.name] = _collect(future)
                    _say_ended(spec, task, outcomes[task.name], say)
        pool.shutdown(wait=True)
    except BaseException:
        _stop(pool)
        raise
    finally:
        _forward(lines, say)
    return outcomes


def _skip(task: Task, outcomes: dict[str, Outcome], spec: WorkerSpec, say: Say) -> bool:
    """Record ``task`` as not run (and say so) when a task it needs failed."""
    failed = [n for n in task.needs if n in outcomes and outcomes[n].error is not None]
    if not failed:
        return False
    outcomes[task.name] = Outcome(error=f"not run: it needs {failed[0]}, which failed")
    say(f"[{spec.system}] {task.name}: {outcomes[task.name].error}")
    return True


def _inputs(
    task: Task, shared: Mapping[str, Any], outcomes: Mapping[str, Outcome]
) -> dict[str, Any]:
    return {**shared, **{name: outcomes[name].value for name in task.needs}}


def _say_started(spec: WorkerSpec, task: Task, say: Say) -> None:
    say(f"[{spec.system}] {task.name}: started")


def _say_ended(spec: WorkerSpec, task: Task, outcome: Outcome, say: Say) -> None:
    if outcome.error is None:
        say(f"[{spec.system}] {task.name}: done in {outcome.seconds:.1f} s")
    else:
        say(f"[{spec.system}] {task.name}: FAILED after {outcome.seconds:.1f} s: {outcome.error}")


def _run(task: Task, ctx: StudyContext, inputs: dict[str, Any]) -> Outcome:
    """Run one task in this process; its error, if any, as one line."""
    start, cpu = time.perf_counter(), time.process_time()
    try:
        value = task.run(ctx, inputs)
    except Exception as exc:  # a study's failure must not lose the others' results
        return Outcome(error=_one_line(exc), seconds=time.perf_counter() - start)
    return Outcome(
        value,
        None,
        time.perf_counter() - start,
        dict(ctx.figures),
        dict(ctx.curves),
        time.process_time() - cpu,
    )


def _one_line(exc: BaseException) -> str:
    """``exc`` as one line; where flinn did not expect it (not a FlinnError), with the file and
    line that raised it."""
    text = " ".join(str(exc).split()) or "(no message)"
    line = f"{type(exc).__name__}: {text}"
    if isinstance(exc, FlinnError) or exc.__traceback__ is None:
        return line
    frame = traceback.extract_tb(exc.__traceback__)[-1]
    return f"{line} (at {Path(frame.filename).name}:{frame.lineno})"


def _collect(future: Future[Outcome]) -> Outcome:
    """A finished worker task's outcome; a worker that died or a value that did not pickle
    becomes the task's error."""
    try:
        return future.result()
    except Exception as exc:
        return Outcome(error=f"its worker process failed: {type(exc).__name__}: {exc}")


# In each worker process: where its study's lines go.
_LINES: Any = None


def _start_worker(lines: Any, threads: int) -> None:
    """A worker's set-up: its thread count, its log lines to the parent, and Ctrl-C left to
    the parent (which stops the workers)."""
    global _LINES
    from ..runtime import set_threads

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    set_threads(threads)
    _LINES = lines


def _run_in_worker(task: Task, spec: WorkerSpec, inputs: dict[str, Any]) -> Outcome:
    """One task in a worker process: no progress bars (they would interleave), its lines sent
    to the parent."""
    return _run(task, spec.context(_LINES.put, progress=False), inputs)


def _forward(lines: Any, say: Say) -> None:
    """Pass the workers' lines that have arrived to ``say``."""
    while True:
        try:
            say(lines.get_nowait())
        except queue_module.Empty:
            return


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop every worker now: no task keeps running after the parent is interrupted."""
    terminate = getattr(pool, "terminate_workers", None)  # Python 3.14
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    if terminate is not None:
        terminate()
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(10)


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """While the workers run, SIGTERM interrupts this process as Ctrl-C does (so that the
    workers are stopped too); only where this is the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
