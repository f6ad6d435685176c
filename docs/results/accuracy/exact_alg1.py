"""How low can L1 go on C2? Algorithm 1 run with C2's exact linearization.

    python docs/results/accuracy/exact_alg1.py

The true C2's linearizing coordinates ``z = (x1, L_f x1, L_f^2 x1)``, its new input
``v = L_f^3 x1 + L_g L_f^2 x1 u`` (both from ``flinn.analytic``, by autodiff) and the exact
zero-order-hold Brunovsky pair replace the networks in Algorithm 1: ``v[k]`` from the
recorded ``x[k]``, ``u[k]``, then ``z[k+1] = A z[k] + B v[k]`` from ``z[0] = phi(x[0])`` and
``x_hat = phi^-1(z)`` (C2's inverse in closed form). The only error left is the zero-order
hold: ``u`` is constant over a sample, ``v`` is not. Scored like flinn's validation error
(mean |x_hat - x| / std_x over the window's steps) on 300 trajectories of the training
set's seed (0), from each trajectory's start as the validation split is scored, and over
windows anywhere in the trajectories. It writes ``c2-diagnosis/exact-alg1.json``, a table
that benchmarks/RESULTS.md section 9 quotes. A diagnosis: it uses the true f.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from flinn.analytic import AnalyticLinearization
from flinn.brunovsky import brunovsky_zoh
from flinn.generation import simulate_dataset
from flinn.systems import get_system

OUT = Path(__file__).parent / "c2-diagnosis" / "exact-alg1.json"


def c2_phi_inverse(z: torch.Tensor, d: float = 0.25) -> torch.Tensor:
    """C2's ``x = phi^-1(z)`` for its exact coordinates, closed form, ``(..., 3)``."""
    z1, z2, z3 = z.unbind(-1)
    x1 = z1
    x2 = (z2 - torch.sin(x1)) / d
    x3 = ((z3 - torch.cos(x1) * z2) / d - d * torch.sin(x1) * torch.cos(x2)) / d
    return torch.stack([x1, x2, x3], -1)


def rollout(lin, ab, x, v, start: int, steps: int):  # noqa: ANN001
    """Algorithm 1 from sample ``start`` for ``steps`` samples with the ZOH pair ``ab``:
    x_hat ``(N, steps, 3)``."""
    a, b = ab
    z = lin.phi(x[:, start])
    out = []
    for k in range(steps):
        z = z @ a.T + v[:, start + k, None] * b.T
        out.append(c2_phi_inverse(z))
    return torch.stack(out, 1)


def main() -> None:
    torch.set_num_threads(1)
    system = get_system("c2")
    lin = AnalyticLinearization(system)
    data = simulate_dataset(system, trajectories=300, seed=0)
    x = torch.from_numpy(np.stack([t.x for t in data]))
    u = torch.from_numpy(np.stack([t.u for t in data]))
    ab = tuple(torch.from_numpy(m) for m in brunovsky_zoh(3, data.dt))
    check = x[:, ::50].reshape(-1, 3)
    assert torch.allclose(c2_phi_inverse(lin.phi(check)), check, atol=1e-9)
    v = lin.input_to_v(x.reshape(-1, 3), u.reshape(-1)).reshape(u.shape)
    std = x.reshape(-1, 3).std(0)
    rows = []
    for where, steps in (("from the start", 50), ("from the start", 100)):
        err = ((rollout(lin, ab, x, v, 0, steps) - x[:, 1 : 1 + steps]).abs() / std).mean((0, 1))
        rows.append([where, steps, *err.tolist(), float(err.mean())])
    for steps in (20, 50, 100):
        starts = range(0, x.shape[1] - steps, 37)
        errs = [
            ((rollout(lin, ab, x, v, s, steps) - x[:, s + 1 : s + 1 + steps]).abs() / std).mean(
                (0, 1)
            )
            for s in starts
        ]
        err = torch.stack(errs).mean(0)
        rows.append(["anywhere (every 37th start)", steps, *err.tolist(), float(err.mean())])
    header = ["windows", "steps", "x1", "x2", "x3", "mean"]
    OUT.write_text(json.dumps({"header": header, "rows": rows}, indent=1) + "\n")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
