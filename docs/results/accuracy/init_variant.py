"""Retrain a run's config on its own data with a changed initial model (not a library option).

    python docs/results/accuracy/init_variant.py SRC_RUN OUT_RUN gain G
    python docs/results/accuracy/init_variant.py SRC_RUN OUT_RUN state-scale F
    python docs/results/accuracy/init_variant.py SRC_RUN OUT_RUN exact-phi STEPS

``gain G``: every MLP's first layer (weights and biases) starts G times larger, so its SiLU
features vary on a finer scale of the normalised state. ``state-scale F``: the state
normaliser's std is divided by F, so the networks see the states F times wider (F near the
data's std gives raw units). ``exact-phi STEPS``: phi starts from a supervised fit of STEPS
Adam steps to the true C2's linearizing coordinates (``fit_phi_to_exact.fit_phi``; it uses
the true f, so it diagnoses training, it is not a method). All replace ``FLNet`` inside
``flinn.training.problem`` for this process only; ``SRC_RUN``'s ``config.toml`` and
``data.npz`` are reused as they are.
"""

from __future__ import annotations

import sys

import torch

import flinn.training.problem as problem
from flinn.data import Dataset
from flinn.models import FLNet
from flinn.models.mlp import MLP
from flinn.training import train
from flinn.training.config import load_config


def variant(kind: str, value: float) -> type[FLNet]:
    """An FLNet subclass whose initial weights or normaliser follow ``kind``."""

    class Variant(FLNet):
        def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
            super().__init__(*args, **kwargs)
            if kind == "gain":
                with torch.no_grad():
                    for mlp in (m for m in self.modules() if isinstance(m, MLP)):
                        first = mlp.net[0]
                        first.weight.mul_(value)
                        first.bias.mul_(value)

        def from_data_statistics(self, x: torch.Tensor, u: torch.Tensor) -> FLNet:
            super().from_data_statistics(x, u)
            if kind == "state-scale":
                with torch.no_grad():
                    self.x_norm.std.div_(value)
            if kind == "exact-phi":
                from fit_phi_to_exact import fit_phi  # this folder's script

                fit_phi(self, int(value))
            return self

    return Variant


def main(src: str, out: str, kind: str, value: str) -> None:
    if kind not in ("gain", "state-scale", "exact-phi"):
        raise SystemExit(f"kind must be gain, state-scale or exact-phi, got {kind!r}")
    torch.set_num_threads(1)
    problem.FLNet = variant(kind, float(value))
    train(Dataset.load(f"{src}/data.npz"), load_config(f"{src}/config.toml"), out, progress=False)


if __name__ == "__main__":
    main(*sys.argv[1:])
