"""An L-BFGS polish of a trained run's best model (issue 24: "a second-order or L-BFGS
polish"), selected on the run's own validation split.

    PYTHONPATH=src python benchmarks/lbfgs_polish.py RUN OUT [ROUNDS] [WINDOWS] [LR]
    PYTHONPATH=src python benchmarks/input_hold.py OUT SYSTEM OUT.json      # the test set

Starts from ``RUN/best.safetensors`` and minimises the run's own training loss
(``flinn_loss`` with the run's config, weights, eps3 and final window) on one fixed batch of
``WINDOWS`` training windows (default 1024, drawn with the run's seed), with
``torch.optim.LBFGS`` (strong-Wolfe line search, history 20, step ``LR``, default 1 as
torch's: a smaller one shortens the first trial step), ``ROUNDS`` rounds of 5
iterations (default 20), in float64 (the model is saved back in float32). After each round
it scores the trainer's validation metric on the run's validation split, and keeps the best
model by that score (the start included), so the polish can only keep or lower the
validation error. ``OUT`` is a copy of the run folder (without ``control/``) whose
``best.safetensors`` is that model, whose ``summary.json`` records it
(``best_validation_error``, ``seconds`` with the polish's added, ``polish``), and
``polish.json`` logs every round.
"""

from __future__ import annotations

import copy
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

from flinn.data import Dataset
from flinn.losses import flinn_loss
from flinn.systems import get_system
from flinn.training import load_checkpoint, load_config
from flinn.training.checkpoint import save_checkpoint
from flinn.training.problem import paper_state_weights, prepare, validation_error

ITERATIONS_PER_ROUND = 5


def _loss(model, problem, x: torch.Tensor, u: torch.Tensor, eps3: float) -> torch.Tensor:  # noqa: ANN001
    config = problem.config
    return flinn_loss(
        model,
        x,
        u,
        eps3=eps3,
        weights=config.loss,
        state_weights=problem.weights,
        eps2=config.eps2,
        step_scale=problem.step_scale,
        step_weights=problem.step_weights,
    ).total


def polish(run: Path, out: Path, rounds: int = 20, windows: int = 1024, lr: float = 1.0) -> dict:
    """Polish ``run``'s best model into the new run folder ``out``; the round log."""
    torch.set_num_threads(1)
    config = load_config(run / "config.toml")
    dataset = Dataset.load(run / "data.npz")
    system = get_system(dataset.system) if dataset.system else None
    problem, _ = prepare(dataset, config, None, paper_state_weights(system), "cpu")
    checkpoint = load_checkpoint(run / "best.safetensors")
    model, eps3 = checkpoint.model.double(), float(checkpoint.info["eps3"])
    window = min(config.window, problem.sampler.max_window())
    rng = np.random.default_rng(config.seed)
    x, u = problem.sampler.sample(windows, window, rng, early_fraction=config.early_windows)
    x, u = x.double(), u.double()
    x_val, u_val = problem.x_val.double(), problem.u_val.double()
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.LBFGS(
        params,
        lr=lr,
        max_iter=ITERATIONS_PER_ROUND,
        history_size=20,
        line_search_fn="strong_wolfe",
    )

    ceiling = None

    def closure() -> torch.Tensor:
        # A trial step whose loss is not finite (a barrier term past its bound) reads as a
        # large finite loss with no gradient, so the line search steps back instead of
        # failing (torch's strong-Wolfe search cannot bracket a NaN).
        optimizer.zero_grad(set_to_none=True)
        loss = _loss(model, problem, x, u, eps3)
        if torch.isfinite(loss):
            loss.backward()
            return loss
        return torch.as_tensor(ceiling, dtype=torch.float64)

    def score() -> tuple[float, float]:
        model.eval()
        with torch.no_grad():
            loss = float(_loss(model, problem, x, u, eps3))
        val = validation_error(model, x_val, u_val)
        model.train()
        return loss, val

    start = time.perf_counter()
    loss, val = score()
    ceiling = 1e6 * max(abs(loss), 1.0)
    log = [{"round": 0, "loss": loss, "validation_error": val, "seconds": 0.0}]
    best_val, best_state, best_round = val, copy.deepcopy(model.state_dict()), 0
    print(f"round 0: loss {loss:.9g}, validation {val:.5g}", flush=True)
    model.train()
    for k in range(1, rounds + 1):
        optimizer.step(closure)
        loss, val = score()
        log.append(
            {
                "round": k,
                "loss": loss,
                "validation_error": val,
                "seconds": time.perf_counter() - start,
            }
        )
        print(f"round {k}: loss {loss:.9g}, validation {val:.5g}", flush=True)
        if not (math.isfinite(loss) and math.isfinite(val)):
            break
        if val < best_val:
            best_val, best_state, best_round = val, copy.deepcopy(model.state_dict()), k
    model.load_state_dict(best_state)
    model = model.float().eval()  # saved in the run's own dtype
    shutil.copytree(run, out, ignore=shutil.ignore_patterns("control", "*.lock", ".lock"))
    record = {
        "from": str(run),
        "rounds": rounds,
        "iterations_per_round": ITERATIONS_PER_ROUND,
        "windows": windows,
        "window": window,
        "lr": lr,
        "best_round": best_round,
        "start_validation_error": log[0]["validation_error"],
        "best_validation_error": best_val,
        "seconds": time.perf_counter() - start,
    }
    save_checkpoint(out / "best.safetensors", model, {**checkpoint.info, "polish": record})
    summary = json.loads((run / "summary.json").read_text())
    seconds = summary["seconds"] + record["seconds"]  # the polish is training too
    summary.update(best_validation_error=best_val, seconds=seconds, polish=record)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "polish.json").write_text(json.dumps({**record, "log": log}, indent=1) + "\n")
    return record


if __name__ == "__main__":
    args = sys.argv[1:]
    sizes = [int(a) for a in args[2:4]]
    lr = [float(a) for a in args[4:5]]
    print(json.dumps(polish(Path(args[0]), Path(args[1]), *sizes, *lr)))
