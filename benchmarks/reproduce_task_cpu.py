"""Each step's CPU seconds of ``flinn reproduce c1 --budget quick``, one after another.

Run: ``PYTHONPATH=SRC python benchmarks/reproduce_task_cpu.py OUT`` with ``SRC`` the
``src`` folder of the code to measure. Runs the reproduction's tasks (``studies/plan.py``) in
this process, in list order, each with the pool's own runner, one torch thread, and writes
``OUT/taskcpu.json``: ``{step: [CPU s, wall s]}`` (``time.process_time`` and
``time.perf_counter`` around each). No report is written; the steps are those of the code
measured (before issue 22's split, the control model's training and benchmark were one).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch

from flinn.evaluation.metrics import DEFAULT_HORIZONS
from flinn.reproduce import STUDIES
from flinn.studies import BUDGETS
from flinn.studies.plan import study_tasks
from flinn.studies.pool import WorkerSpec, _inputs, _run


def main() -> None:
    torch.set_num_threads(1)
    out = Path(sys.argv[1])
    out.mkdir(parents=True)
    spec = WorkerSpec("c1", BUDGETS["quick"], out, "cpu", 1)
    shared = {"horizons": [h for h in DEFAULT_HORIZONS if h <= 2.0 + 1e-9], "model_run": None}
    outcomes, rows = {}, {}
    for task in study_tasks(STUDIES, reuse=False):
        ctx = spec.context(lambda _: None, progress=False)
        cpu, wall = time.process_time(), time.perf_counter()
        outcomes[task.name] = _run(task, ctx, _inputs(task, shared, outcomes))
        rows[task.name] = (time.process_time() - cpu, time.perf_counter() - wall)
        print(f"{task.name}: {rows[task.name][0]:.1f} s CPU, {rows[task.name][1]:.1f} s wall")
    (out / "taskcpu.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
