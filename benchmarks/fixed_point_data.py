"""C2 data on which the model's discretization is exact: ``v`` held, not ``u``.

The paper's data hold ``u`` over each sample; the exact linearization's ``v = L_f^3 h +
L_g L_f^2 h u`` then varies within the sample, so ``z[k+1] = A_d z[k] + B_d v[k]`` (the
zero-order-hold chain the model uses) is only approximate. Here the plant is driven instead by
the continuous feedback ``u(t) = (v_k - L_f^3 h(x(t))) / L_g L_f^2 h(x(t))`` with ``v_k``
held over each sample, so ``z`` follows the ZOH chain exactly and the exact linearization is
the loss's global minimum (L1 = 0 up to float error). The initial states are those of the
default C2 data (seed 0), and ``v_k`` the mean of its ``v`` at the sample's two ends under the
held ``u_k``. The samples are
computed in z (the chain, exact) and mapped back by Newton; ``u_k = u(t_k)`` is what a log
would record. A diagnosis (it uses the true f).
"""

from __future__ import annotations

import numpy as np
import torch

from flinn.analytic import AnalyticLinearization
from flinn.brunovsky import brunovsky_zoh
from flinn.data import Dataset
from flinn.generation import simulate_dataset
from flinn.systems import get_system


def held_v_dataset(trajectories: int | None = None) -> Dataset:
    """The held-``v`` twin of ``simulate_dataset(C2, trajectories, seed=0)`` (None: the
    paper's 3,500; same shapes, dt and v_k)."""
    system = get_system("c2")
    lin = AnalyticLinearization(system)
    base = simulate_dataset(system, trajectories, seed=0)
    x = torch.as_tensor(np.stack([t.x for t in base]), dtype=torch.float64)
    u = torch.as_tensor(np.stack([t.u for t in base]), dtype=torch.float64)
    count, steps, n = x.shape
    drift, gain = lin.drift_and_gain(x.reshape(-1, n))
    v_start = (drift + gain * u.reshape(-1)).reshape(count, steps)
    # The held u's v at the sample's end (u[k] still applied): their mean keeps the
    # trajectories near the default data's, whose v drifts within each sample.
    u_end = torch.cat([u[:, :-1], u[:, -1:]], dim=1).reshape(-1)
    drift, gain = lin.drift_and_gain(torch.cat([x[:, 1:], x[:, -1:]], dim=1).reshape(-1, n))
    v = 0.5 * (v_start + (drift + gain * u_end).reshape(count, steps))
    a_d, b_d = (torch.as_tensor(m) for m in brunovsky_zoh(n, base.dt))
    z = torch.empty_like(x)
    z[:, 0] = lin.phi(x[:, 0])
    for k in range(steps - 1):
        z[:, k + 1] = z[:, k] @ a_d.T + v[:, k, None] * b_d[:, 0]
    x_new, residual = lin.phi_inverse_residual(z.reshape(-1, n), x.reshape(-1, n))
    if not bool((residual <= lin.newton_tol).all()):
        raise RuntimeError(f"Newton failed at {int((residual > lin.newton_tol).sum())} samples")
    drift, gain = lin.drift_and_gain(x_new)
    u_new = ((v.reshape(-1) - drift) / gain).reshape(count, steps)
    return Dataset(
        x_new.reshape(count, steps, n).numpy(),
        u_new.numpy(),
        base.dt,
        system="c2",
        state_names=base.state_names,
        metadata={"made_by": "benchmarks/fixed_point_data.py: v held over each sample"},
    )
