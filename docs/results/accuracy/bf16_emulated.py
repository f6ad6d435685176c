"""C1 recipe training with bf16 autocast's numerics, emulated in float32.

Run: ``python docs/results/accuracy/bf16_emulated.py bf16|fp32 SEED OUT``.

The machine of this measurement (AMD EPYC, AVX2, no bf16 matmul units) runs real
``torch.autocast("cpu", torch.bfloat16)`` 7x slower than float32, so the numerics are
emulated instead: while gradients are on (training steps), every MLP layer rounds its input,
weight, bias and output to bfloat16, and its gradients to bfloat16 on the way back, as
oneDNN's bf16 GEMM under autocast does (bf16 operands, fp32 accumulation, a bf16 result).
SiLU's output is rounded too. Validation runs in plain float32, so the best validation error
compares directly with a float32 run of the same seed.
"""

from __future__ import annotations

import sys

import torch
from torch import nn

import flinn.models.mlp as mlp
from flinn.cli import main


class RoundBF16(torch.autograd.Function):
    """Identity that rounds its value, and its gradient, to bfloat16."""

    @staticmethod
    def forward(ctx, x):  # noqa: D102
        return x.to(torch.bfloat16).to(x.dtype)

    @staticmethod
    def backward(ctx, g):  # noqa: D102
        return g.to(torch.bfloat16).to(g.dtype)


def _emulated(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    r = RoundBF16.apply
    for layer in net:
        if isinstance(layer, nn.Linear):
            x = r(nn.functional.linear(r(x), r(layer.weight), r(layer.bias)))
        else:
            x = r(layer(x))
    return x


def _install() -> None:
    plain = mlp.MLP.forward

    def forward(self: mlp.MLP, x: torch.Tensor) -> torch.Tensor:
        if not torch.is_grad_enabled():
            return plain(self, x)
        flat = x.reshape(-1, x.shape[-1])
        out = torch.cat([_emulated(self.net, part) for part in flat.split(mlp.CHUNK_ROWS)])
        return out.reshape(*x.shape[:-1], self.out_features)

    mlp.MLP.forward = forward


if __name__ == "__main__":
    mode, seed, out = sys.argv[1:4]
    if mode == "bf16":
        _install()
    sys.exit(main(["train", "--system", "c1", "--seed", seed, "--out", out]))
