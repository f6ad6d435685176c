"""C2: train the recipe from a start matched to the exact linearization in all five parts.

    python docs/results/accuracy/exact_start.py OUT_RUN [FIT_STEPS]

Before training, on 40,000 states (20,000 from the box, 20,000 from the training
trajectories): phi is fitted (Adam, FIT_STEPS steps, default 6,000) to the true C2's
coordinates ``T = (x1, L_f x1, L_f^2 x1)`` divided by their std ``s``; A and B are set to the
chain those coordinates obey (``A_c[i, i+1] = s[i+1] / s[i]``, ``B_c = e_3``, so that
``v = v_exact / s[3]``); alpha and beta are fitted to the matching input map in the model's
normalised input units. Then the C2 recipe trains on its own default data (seed 0) as
``flinn train --system c2`` does. It writes ``OUT_RUN`` (a run folder) and
``c2-diagnosis/exact-start.json``, a table of each fit's held-out rms error / std and the
validation errors before training and at its best (benchmarks/RESULTS.md section 9). A
diagnosis: the start uses the true f.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch

import flinn.training.problem as problem
from flinn.analytic import AnalyticLinearization
from flinn.generation import simulate_dataset
from flinn.models import FLNet
from flinn.systems import get_system
from flinn.training import train
from flinn.training.recipes import default_config

OUT = Path(__file__).parent / "c2-diagnosis" / "exact-start.json"
SYSTEM = get_system("c2")
LIN = AnalyticLinearization(SYSTEM)
REPORT: dict[str, object] = {}


def _fit(params, predict, target, x, steps, tag):  # noqa: ANN001
    """Adam (lr 2e-3, batch 256) on the first 80 % of ``x``; held-out rms / std to REPORT."""
    optimizer = torch.optim.Adam(params, lr=2e-3)
    scale = target.std(0).clamp_min(1e-9)
    n_fit = int(0.8 * len(x))
    for _ in range(steps + 1):
        idx = torch.randint(0, n_fit, (256,))
        loss = (((predict(x[idx]) - target[idx]) / scale) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        err = (((predict(x[n_fit:]) - target[n_fit:]) / scale) ** 2).mean(0).sqrt()
    print(f"{tag}: held-out rms / std {err.numpy().round(4)}", flush=True)
    REPORT[tag] = err.tolist()


def matched(fit_steps: int) -> type[FLNet]:
    """An FLNet whose start is fitted to C2's exact linearization once its normalisers are."""

    class Matched(FLNet):
        def from_data_statistics(self, x: torch.Tensor, u: torch.Tensor) -> FLNet:
            super().from_data_statistics(x, u)
            torch.manual_seed(0)  # the fits' batches (the trainer seeds only after this)
            gen = torch.Generator().manual_seed(0)
            box = SYSTEM.sample_initial_states(20000, gen)
            flat = x.reshape(-1, 3).double()
            pick = torch.randperm(len(flat), generator=gen)[:20000]
            states = torch.cat([box, flat[pick]])[torch.randperm(40000, generator=gen)]
            t = LIN.phi(states)
            s = t.std(0)
            _fit(
                list(self.inn.parameters()),
                self.phi,
                (t / s).float(),
                states.float(),
                fit_steps,
                "phi",
            )
            a3, b0 = LIN.drift_and_gain(states)
            mean, std = float(self.u_norm.mean[0]), float(self.u_norm.std[0])
            with torch.no_grad():
                a_c = torch.zeros(3, 3)
                for i in range(2):
                    a_c[i, i + 1] = s[i + 1] / s[i]
                self.linear.delta_a.copy_((a_c - self.linear._shift) / self.linear.rate_scale)
                self.linear.delta_b.zero_()
            xs = states.float()
            a_target = (-(a3 + b0 * mean) / (b0 * std)).float()
            b_target = (s[2] / (b0 * std)).float()
            _fit(
                list(self.alpha_net.parameters()),
                lambda xb: self.alpha_net(self.x_norm(xb))[..., 0],
                a_target,
                xs,
                fit_steps,
                "alpha",
            )
            _fit(
                list(self.beta_net.parameters()),
                lambda xb: self.beta_net(self.x_norm(xb))[..., 0],
                b_target,
                xs,
                2000,
                "beta",
            )
            return self

    return Matched


def main(out: str, fit_steps: str = "6000") -> None:
    torch.set_num_threads(1)
    problem.FLNet = matched(int(fit_steps))
    start = time.perf_counter()
    result = train(simulate_dataset(SYSTEM, seed=0), default_config("c2"), out, progress=False)
    REPORT["train_seconds"] = time.perf_counter() - start
    REPORT["initial_validation_error"] = result.initial_validation_error
    REPORT["best_validation_error"] = result.best_validation_error
    phi, alpha = REPORT["phi"], REPORT["alpha"]  # beta's target is a constant: no ratio
    rows = [[f"phi fit, held-out rms / std of z{i + 1}", e] for i, e in enumerate(phi)]
    rows += [
        ["alpha fit, held-out rms / std", alpha],
        ["validation error before training", REPORT["initial_validation_error"]],
        ["best validation error", REPORT["best_validation_error"]],
        ["training seconds (this machine)", REPORT["train_seconds"]],
    ]
    OUT.write_text(json.dumps({"header": ["quantity", "value"], "rows": rows}, indent=1) + "\n")
    print(json.dumps(rows))


if __name__ == "__main__":
    main(*sys.argv[1:])
