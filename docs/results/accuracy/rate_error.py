"""Where a trained model's one-step map is wrong: its rate error against the true system,
regressed on candidate terms.

    python docs/results/accuracy/rate_error.py RUN SYSTEM

On 20,000 states drawn uniformly from the system's initial box with inputs u ~ N(0, 2^2),
the learned one-step map ``phi^-1(A phi(x) + B v)`` (float64) is compared with one RK4 step
of the true system over the model's sampling period. Per state it prints the rms rate error
and the least-squares fit of that error on ``[1, x_1..x_n, sin x_1, u]`` with its R^2: a
coefficient near -1 on a term with R^2 near 1 says the model leaves that term out.
"""

from __future__ import annotations

import sys

import numpy as np
import torch

import flinn
from flinn.simulate import rk4_step
from flinn.systems import get_system


def main(run: str, system_name: str, count: int = 20000) -> None:
    torch.set_num_threads(1)
    model, system = flinn.load(run).double(), get_system(system_name)
    gen = torch.Generator().manual_seed(0)
    x = system.sample_initial_states(count, gen)
    u = 2.0 * torch.randn(count, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        x_hat = model.phi_inverse(model.linear.step(model.phi(x), model.input_to_v(x, u)))
    x_true = rk4_step(lambda _t, state: system.dynamics(state, u), 0.0, x, model.dt)
    err = ((x_hat - x_true) / model.dt).numpy()
    features = np.column_stack([np.ones(count), x.numpy(), np.sin(x[:, 0].numpy()), u.numpy()])
    rate = ((x_true - x) / model.dt).numpy()
    print("rms rate error", np.sqrt((err**2).mean(0)), "rms true rate", np.sqrt((rate**2).mean(0)))
    for i in range(err.shape[1]):
        coef, *_ = np.linalg.lstsq(features, err[:, i], rcond=None)
        resid = err[:, i] - features @ coef
        r2 = 1.0 - (resid**2).sum() / ((err[:, i] - err[:, i].mean()) ** 2).sum()
        print(f"x{i + 1}: on [1, x, sin x1, u]", np.round(coef, 3), "R2", round(float(r2), 3))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
