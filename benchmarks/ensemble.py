"""An ensemble of trained runs on the 50 fresh test trajectories (issue 24: "ensembles").

    PYTHONPATH=src python benchmarks/ensemble.py SYSTEM OUT.json RUN [RUN ...]

Each run's best model predicts the test trajectories of docs/results/defaults (``flinn
simulate --system S --trajectories 50 --seed 1000``) in Algorithm 1 with its own hold, in
float64, as ``benchmarks/input_hold.py`` scores them; the ensemble's prediction is the mean
of the members' predicted states at every step. Writes the mean |error| per horizon and
state of each member and of the ensemble.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

from flinn.evaluation.metrics import error_at_horizons
from flinn.generation import simulate_experiment
from flinn.systems import get_system
from flinn.training import load_checkpoint

HORIZONS = (0.1, 0.5, 1.0, 2.0)


def _prediction(run: str, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``run``'s best model's Algorithm 1 on ``x`` ``(N, K+1, n)`` under ``u`` ``(N, K+1)``."""
    model = load_checkpoint(Path(run) / "best.safetensors").model.double().eval()
    hold = model.config.input_hold or "zoh"
    with torch.no_grad():
        x_hat = model.predict(torch.as_tensor(x), torch.as_tensor(u), hold=hold).numpy()
    return np.concatenate([x[:, :1], x_hat], axis=1)


def main(system: str, out: str, runs: list[str]) -> None:
    torch.set_num_threads(1)
    test = simulate_experiment(get_system(system), trajectories=50, seed=1000).dataset
    x, u = np.array(test.x, np.float64), np.array(test.u, np.float64)
    predictions = [_prediction(run, x, u) for run in runs]

    def score(pred: np.ndarray) -> list:
        return error_at_horizons(pred, x, test.dt, HORIZONS).mean_abs_error.tolist()

    result = {
        "system": system,
        "runs": runs,
        "horizons": list(HORIZONS),
        "state_names": list(test.state_names),
        "members": [score(p) for p in predictions],
        "ensemble": score(np.mean(predictions, axis=0)),
    }
    Path(out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({"ensemble": result["ensemble"]}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
