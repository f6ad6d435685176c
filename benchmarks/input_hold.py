"""One run's best model on the 50 fresh test trajectories, in Algorithm 1 with each hold of v.

    PYTHONPATH=src python benchmarks/input_hold.py RUN SYSTEM OUT.json
    PYTHONPATH=src python benchmarks/input_hold.py untrained[:PRIOR] SYSTEM OUT.json

``untrained``: the ``--prior PRIOR`` model (default ``nominal``) before its first step (the
prior alone in Algorithm 1, zero corrections), built on ``flinn train --system SYSTEM``'s
default data; its summary is its validation error with each hold. With the true system as
the prior (``untrained:benchmarks/c2_true_prior.py:TRUE``, PYTHONPATH=src:benchmarks) it is
the exact linearization.

The test set is that of docs/results/defaults (``flinn simulate --system S --trajectories 50
--seed 1000``), so the analytic baseline and the no-prior defaults there are measured on the
same trajectories. A model trained with ``input_hold = "foh"`` is scored both ways: with the
ramp (what ``flinn evaluate`` reports for it) and with the zero-order hold (the paper's
Algorithm 1, which sees no measured state after a step's start). Both feed ``v`` from the
measured states, as Algorithm 1 does; a third score, ``free``, feeds it from the model's own
predictions (a simulation from x(0) and the inputs alone; with the ramp, its end value
``v(x_hat[k+1], u[k])`` by three fixed-point passes), for each hold. Writes the mean |error|
per horizon and state for each, the run's summary (best validation error, epochs, seconds)
and its config's hold. Models trained without the ramp are scored the same way.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from flinn.evaluation.metrics import error_at_horizons
from flinn.generation import simulate_experiment
from flinn.systems import get_system
from flinn.training import load_checkpoint
from flinn.training.problem import prepare, validation_error
from flinn.training.recipes import default_config

HORIZONS = (0.1, 0.5, 1.0, 2.0)


def _errors(model, x: np.ndarray, u: np.ndarray, dt: float, hold: str) -> list:  # noqa: ANN001
    with torch.no_grad():
        x_hat = model.predict(torch.as_tensor(x), torch.as_tensor(u), hold=hold).double().numpy()
    full = np.concatenate([x[:, :1], x_hat], axis=1)
    return error_at_horizons(full, x, dt, HORIZONS).mean_abs_error.tolist()


@torch.no_grad()
def free_run(model, x0: torch.Tensor, u: torch.Tensor, hold: str, passes: int = 3) -> torch.Tensor:  # noqa: ANN001
    """States ``(N, K+1, n)`` simulated by the model from ``x0`` ``(N, n)`` under ``u``
    ``(N, K+1)``, ``v`` from its own predicted states."""
    a, b = model.linear.matrices()
    b1 = model.linear.ramp_matrix()[:, 0]
    b = b[:, 0]
    x, out = x0, [x0]
    z = model.phi(x0)
    for k in range(u.shape[1] - 1):
        v = model.input_to_v(x, u[:, k])
        z_next = z @ a.T + v[:, None] * b
        x_next = model.phi_inverse(z_next, guess=x)
        for _ in range(passes if hold == "foh" else 0):
            ramp = model.input_to_v(x_next, u[:, k]) - v
            x_next = model.phi_inverse(z_next + ramp[:, None] * b1, guess=x_next)
        if hold == "foh":
            z_next = z_next + ramp[:, None] * b1
        x, z = x_next, z_next
        out.append(x)
    return torch.stack(out, dim=1)


def _free_errors(model, x: np.ndarray, u: np.ndarray, dt: float, hold: str) -> list:  # noqa: ANN001
    steps = int(round(max(HORIZONS) / dt)) + 1
    sim = free_run(model, torch.as_tensor(x[:, 0]), torch.as_tensor(u[:, :steps]), hold)
    return error_at_horizons(
        sim.double().numpy(), x[:, :steps], dt, HORIZONS
    ).mean_abs_error.tolist()


def _untrained(system: str, prior: str) -> tuple:
    """The ``prior`` model of ``system``'s recipe before training, and its validation error
    (the trainer's metric on its validation split) with each hold."""
    config = default_config(system)
    data = simulate_experiment(get_system(system), seed=config.seed).dataset
    scores = {}
    for hold in ("zoh", "foh"):
        model_config = dataclasses.replace(config.model, prior=prior, input_hold=hold)
        problem, model = prepare(data, config.replace(model=model_config))
        scores[hold] = validation_error(model, problem.x_val, problem.u_val)
    return model, {"validation_error": scores}


def main(run: str, system: str, out: str) -> None:
    torch.set_num_threads(1)
    if run.startswith("untrained"):
        model, summary = _untrained(system, run.partition(":")[2] or "nominal")
        model = model.double()
    else:
        model = load_checkpoint(Path(run) / "best.safetensors").model.double()
        summary = json.loads((Path(run) / "summary.json").read_text())
    test = simulate_experiment(get_system(system), trajectories=50, seed=1000).dataset
    x, u = np.array(test.x, np.float64), np.array(test.u, np.float64)
    result = {
        "run": str(run),
        "system": system,
        "input_hold": model.config.input_hold,
        "prior": model.config.prior,
        "horizons": list(HORIZONS),
        "state_names": list(test.state_names),
        "summary": summary
        if run.startswith("untrained")
        else {
            k: summary.get(k)
            for k in (
                "best_validation_error",
                "initial_validation_error",
                "best_epoch",
                "epochs_run",
                "seconds",
            )
        },
        "mean_abs_error": {h: _errors(model, x, u, test.dt, h) for h in ("foh", "zoh")},
        "free_run_mean_abs_error": {
            h: _free_errors(model, x, u, test.dt, h) for h in ("foh", "zoh")
        },
    }
    Path(out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: result[k] for k in ("mean_abs_error", "free_run_mean_abs_error")}))


if __name__ == "__main__":
    main(*sys.argv[1:4])
