"""A prototype, not in flinn: phi's first coordinate pinned to the output state x1.

    PYTHONPATH=src python docs/results/prior/horizons/pinned_output.py SYSTEM SEED RUN OUT.json

Patches flinn's classes in this process only: every coupling block leaves coordinate 1 (the
normalised x1) as it is, and the final invertible layer's first row is ``(u11, 0, ..., 0)``,
so ``z1 = u11 x1_norm + b1``: the output's own chain coordinate, as in the exact
linearization (``z1 = h(x) = x1``). Then trains the no-prior recipe (``flinn train --system
SYSTEM --seed SEED --no-control-model --threads 1 --out RUN``) and scores it as
benchmarks/input_hold.py does, in the same patched process (a fresh one would load the
checkpoint without the pin).
"""

import sys
from pathlib import Path

import torch

from flinn.cli import main
from flinn.models import coupling, linear

sys.path.insert(0, str(Path(__file__).resolve().parents[4] / "benchmarks"))
import input_hold  # noqa: E402 (benchmarks/ is put on the path above)

_FACTORS = linear.InvertibleLinear.factors


def _forward(self, x):  # noqa: ANN001, ANN202
    cols = list(x.unbind(-1))
    log_det = torch.zeros_like(cols[0])
    for i in range(1, self.n):  # coordinate 0, the output, passes unchanged
        s, t = self._scale_shift(i, cols)
        cols[i] = cols[i] * torch.exp(s) + t
        log_det = log_det + s
    return torch.stack(cols, dim=-1), log_det


def _inverse(self, z):  # noqa: ANN001, ANN202
    cols = list(z.unbind(-1))
    for i in reversed(range(1, self.n)):
        s, t = self._scale_shift(i, cols)
        cols[i] = (cols[i] - t) * torch.exp(-s)
    return torch.stack(cols, dim=-1)


def _factors(self):  # noqa: ANN001, ANN202
    p, lower, upper = _FACTORS(self)
    mask = torch.ones_like(upper)
    mask[0, 1:] = 0.0  # W's first row is U's: (u11, 0, ..., 0)
    return p, lower, upper * mask


def run(system: str, seed: str, out: str, score: str) -> None:
    coupling.CoordinateCoupling.forward_with_log_det = _forward
    coupling.CoordinateCoupling.inverse = _inverse
    linear.InvertibleLinear.factors = _factors
    train = ["train", "--system", system, "--seed", seed, "--no-control-model"]
    assert main([*train, "--threads", "1", "--out", out]) == 0
    input_hold.main(out, system, score)


if __name__ == "__main__":
    run(*sys.argv[1:5])
