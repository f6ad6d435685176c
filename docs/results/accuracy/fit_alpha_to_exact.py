"""Can an MLP of the C2 recipe's width hold C2's exact input map? A supervised fit.

    python docs/results/accuracy/fit_alpha_to_exact.py [STEPS]

The target is the true C2's ``alpha(x) = -L_f^3 x1 / L_g L_f^2 x1`` (``flinn.analytic``)
on the 40,000 box states of ``fit_phi_to_exact.py``, standardised; inputs are the states
divided by their std (as flinn's normaliser does). A SiLU MLP (``flinn.models.mlp.MLP``) of
each width is fitted by Adam (lr 2e-3, cosine decay to 0, batch 256, STEPS steps, default
20,000) on 30,000 states and scored on the other 10,000: the rms error in units of the
target's std. It writes ``c2-diagnosis/alpha-fit.json``, a table that benchmarks/RESULTS.md
section 9 quotes. A diagnosis: it uses the true f.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch
from fit_phi_to_exact import box_states  # this folder's script

from flinn.analytic import AnalyticLinearization
from flinn.models.mlp import MLP
from flinn.systems import get_system

OUT = Path(__file__).parent / "c2-diagnosis" / "alpha-fit.json"
WIDTHS = ((64, 64), (128, 128), (64, 64, 64))


def fit(hidden: tuple[int, ...], x: torch.Tensor, target: torch.Tensor, steps: int) -> float:
    """Held-out rms error / std of an MLP of ``hidden`` widths after ``steps`` Adam steps."""
    torch.manual_seed(1)
    net = MLP(3, 1, hidden)
    optimizer = torch.optim.Adam(net.parameters(), lr=2e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    for _ in range(steps):
        idx = torch.randint(0, 30000, (256,))
        loss = ((net(x[idx])[:, 0] - target[idx]) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
    with torch.no_grad():
        return float(((net(x[30000:])[:, 0] - target[30000:]) ** 2).mean().sqrt())


def main(steps: int = 20000) -> None:
    torch.set_num_threads(1)
    x = box_states()
    a, b = AnalyticLinearization(get_system("c2")).drift_and_gain(x)
    alpha = -a / b
    target = ((alpha - alpha.mean()) / alpha.std()).float()
    xs = (x / x.std(0)).float()
    rows = []
    for hidden in WIDTHS:
        start = time.perf_counter()
        err = fit(hidden, xs, target, steps)
        took = time.perf_counter() - start
        rows.append([" x ".join(map(str, hidden)), steps, err])
        print(f"hidden {hidden}, {steps} steps ({took:.0f} s): held-out rms / std {err:.3f}")
    header = ["hidden widths", "Adam steps", "held-out rms error / std"]
    OUT.write_text(json.dumps({"header": header, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
