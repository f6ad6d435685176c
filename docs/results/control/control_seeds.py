"""The per-seed closed-loop benchmarks of docs/closed_loop_notes.md, section 11 (issue 7).

For one system and seed: the paper's training set (seed 0, as ``flinn reproduce``
simulates it), the control study's model at the paper budget
(``flinn.studies.control.control_model``: the recipe with the one-step term, then one
identification round), and the 20-start benchmark on the true system, written as JSON in the
format of ``flinn control --json`` with the training record under ``"training"``.

Run: ``python docs/results/control/control_seeds.py c1 0 runs/control-c1-seed0``
(system, seed, work folder); the JSON is ``<work folder>/benchmark.json``. Each seed took
5-6 minutes on one thread of the 2-core machine.
"""

import json
import sys
from pathlib import Path

import torch

from flinn.evaluation.control_benchmark import BenchmarkConfig, run_control_benchmark
from flinn.reproduce import TRAIN_SEED
from flinn.studies.context import BUDGETS, StudyContext
from flinn.studies.control import control_model
from flinn.systems import get_system


def main(name: str, seed: int, out: Path) -> None:
    torch.set_num_threads(1)
    system = get_system(name)
    ctx = StudyContext(system, BUDGETS["paper"], out, print, "cpu")
    train = ctx.simulate(ctx.paper.trajectories, seed=TRAIN_SEED)
    model, training = control_model(ctx, train, seed=seed)
    model.eval()
    bench = run_control_benchmark(model, system, BenchmarkConfig(starts=20)).to_dict()
    bench["training"] = training
    (out / "benchmark.json").write_text(json.dumps(bench, indent=1), encoding="utf-8")
    print(f"wrote {out / 'benchmark.json'}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), Path(sys.argv[3]))
