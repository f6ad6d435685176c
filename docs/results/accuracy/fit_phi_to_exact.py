"""Can the C2 recipe's phi represent C2's exact linearizing coordinates? A supervised fit.

    python docs/results/accuracy/fit_phi_to_exact.py

Targets are ``T(x) = (x1, L_f x1, L_f^2 x1)`` of the true C2 (``flinn.analytic``) on 40,000
states drawn uniformly from the box, each component standardised (phi's final invertible
linear layer absorbs any affine change). Adam (lr 2e-3, batch 256) fits ``model.phi`` to
them; every 1,000 steps it prints the rms error per component on 10,000 held-out states,
in units of that component's std.
"""

from __future__ import annotations

import time

import torch

from flinn.analytic import AnalyticLinearization
from flinn.models import FLNet
from flinn.systems import get_system
from flinn.training.recipes import default_config


def box_states() -> torch.Tensor:
    """The 40,000 C2 states of the fit (float64), after seeding torch's global RNG with 0."""
    torch.manual_seed(0)
    return get_system("c2").sample_initial_states(40000, torch.default_generator)


def fit_phi(model: FLNet, steps: int, say: bool = False) -> None:
    """Fit ``model.phi`` (its normalisers already set) to C2's standardised exact coordinates."""
    x = box_states()
    t = AnalyticLinearization(get_system("c2")).phi(x)
    target = ((t - t.mean(0)) / t.std(0)).float()
    x = x.float()
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    start = time.perf_counter()
    for step in range(steps + 1):
        idx = torch.randint(0, 30000, (256,))
        loss = ((model.phi(x[idx]) - target[idx]) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if say and step % 1000 == 0:
            with torch.no_grad():
                err = ((model.phi(x[30000:]) - target[30000:]) ** 2).mean(0).sqrt()
            took = time.perf_counter() - start
            print(f"step {step} ({took:.0f} s): held-out rms per z / std {err.numpy().round(4)}")


def main(steps: int = 6000) -> None:
    torch.set_num_threads(1)
    x = box_states()
    model = FLNet(3, get_system("c2").paper.dt, default_config("c2").model)
    model.from_data_statistics(x.float(), torch.zeros(10))
    fit_phi(model, steps, say=True)


if __name__ == "__main__":
    main()
