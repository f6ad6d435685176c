"""The learned MPC's own machinery on the arm's exact linearisation: how much of the arm row's
gap to the nonlinear MPC is the model's, and how much the MPC's.

``flinn.feedback.mpc.MPCController`` runs unchanged on a stand-in model whose maps are the
true arm's (``AnalyticLinearization(TwoLinkArm())``: ``z = (q1, dq1, q2, dq2)``,
``u = alpha(x) + beta(x) v`` exact, ``(A, B)`` the zero-order-hold double integrators at the
arm's ``dt``). The comparison is the arm row's (``flinn control --system arm --mpc 1.0 --lqr
10 10 1 1 0.1 0.1 --u-limit 12 --x-eq -1.2 0.5 0 0 --x-limit dq1 L``), run by
:func:`flinn.evaluation.mpc_comparison.compare_mpc` for each hold; ``--run RUN`` adds the
learned model of that run on the same set-up, so both lines come from one process.

    PYTHONPATH=src python benchmarks/mpc_exact_maps.py --limit 2.5 --json out.json
"""

from __future__ import annotations

import argparse
import json
import sys
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from flinn.analytic import AnalyticLinearization
from flinn.brunovsky import block_brunovsky_zoh
from flinn.evaluation import mpc_comparison as mc
from flinn.systems import get_system

torch.set_num_threads(1)
ORDER = [0, 2, 1, 3]  # z = (q1, dq1, q2, dq2) from x = (q1, q2, dq1, dq2)


class ExactArm(torch.nn.Module):
    """The true arm's feedback linearisation with a learned model's interface."""

    indices = (2, 2)

    def __init__(self, dt: float) -> None:
        super().__init__()
        self.system = get_system("arm")
        self.lin = AnalyticLinearization(self.system)
        self.dt, self.n, self.m = float(dt), 4, 2
        self.config = SimpleNamespace(outputs=(0, 1))  # q1, q2 held offset-free
        a, b = block_brunovsky_zoh(self.indices, dt)
        self.A = torch.as_tensor(a, dtype=torch.float64)
        self.B = torch.as_tensor(b, dtype=torch.float64)
        x = torch.randn(16, 4, dtype=torch.float64)
        assert torch.allclose(self.phi(x), self.lin.phi(x), atol=1e-12)

    def phi(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, ORDER]

    def phi_inverse(self, z: torch.Tensor) -> torch.Tensor:
        return z[:, ORDER]  # the permutation is its own inverse

    def alpha_beta(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = x.to(torch.float64)
        return self.lin.alpha(x), self.lin.beta(x)


def compare(
    model: Any, limit: float, hold: str, nonlinear: bool, input_model: str
) -> dict[str, Any]:
    cfg = mc.ComparisonConfig(
        Q=np.diag([10.0, 10.0, 1.0, 1.0]),
        R=0.1,
        u_limit=12.0,
        x_limits={2: limit},
        x_eq=(-1.2, 0.5, 0.0, 0.0),
        nonlinear=nonlinear,
        mpc_hold=hold,
        mpc_input_model=input_model,
    )
    out = mc.compare_mpc(model, get_system("arm"), cfg)
    return {"lines": mc.comparison_lines(out), **out.to_dict()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limit", type=float, default=2.5, help="|dq1| limit, rad/s")
    parser.add_argument("--dt", type=float, default=0.005, help="the arm model's period, s")
    parser.add_argument("--run", help="also the learned model of this run folder")
    parser.add_argument("--holds", nargs="+", default=["v", "u"])
    parser.add_argument("--input-models", nargs="+", default=["frozen", "tangent"])
    parser.add_argument("--no-nmpc", action="store_true", help="leave the nonlinear MPC out")
    parser.add_argument("--json", required=True)
    args = parser.parse_args()
    result: dict[str, Any] = {
        "command": " ".join(["python benchmarks/mpc_exact_maps.py", *sys.argv[1:]])
    }
    exact = ExactArm(args.dt)
    learned = None
    if args.run:
        from flinn.training import load_run

        learned = load_run(args.run).model.eval()
    first = not args.no_nmpc
    for hold in args.holds:
        for kind in args.input_models:
            for name, model in (("exact", exact), ("learned", learned)):
                if model is None:
                    continue
                key = f"{name}_hold_{hold}_{kind}"
                result[key] = compare(model, args.limit, hold, first, kind)
                first = False
                print(key, *result[key]["lines"], sep="\n", flush=True)
    with open(args.json, "w") as fh:
        json.dump(result, fh, indent=1)


if __name__ == "__main__":
    main()
