"""A training step with the nominal-model prior against the same step without it.

Run: ``PYTHONPATH=src python benchmarks/bench_prior_step.py [--rounds 7] [c1 c2 c3]``.
Prints numbers; asserts nothing.

Per system: the recipe's loss (forward and backward, one torch thread) on one batch of the
recipe's windows, cut from 20 simulated trajectories, with ``--prior nominal`` (its ramp and
Newton inverse) and without a prior, timed in interleaved rounds so that both see the same
share of a busy machine; the ratio is what the prior costs per step. The prior model is
untrained (zero corrections), so its predictions, and with them the Newton iterations it
needs from the measured states, are those of its first epochs.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable

import torch
from bench_step import medians  # benchmarks/ is on the path of its scripts

from flinn import simulate_dataset
from flinn.losses import eps3_from_inputs, flinn_loss
from flinn.models import FLNet
from flinn.runtime import set_threads
from flinn.systems import get_system
from flinn.training.prior import prior_maps, with_prior
from flinn.training.recipes import default_config


def _step(model: FLNet, x: torch.Tensor, u: torch.Tensor, config) -> Callable[[], None]:  # noqa: ANN001
    eps3 = eps3_from_inputs(model, u)

    def step() -> None:
        model.zero_grad(set_to_none=True)
        flinn_loss(model, x, u, eps3=eps3, weights=config.loss).total.backward()

    return step


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("systems", nargs="*", default=["c1", "c2", "c3"])
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args(argv)
    threads = set_threads(1)
    print(f"torch {torch.__version__}, threads {threads}, median of {args.rounds} rounds")
    for name in args.systems:
        plain = default_config(name)
        model_config = dataclasses.replace(plain.model, prior="nominal")
        prior = with_prior(plain.replace(model=model_config), name)
        data = simulate_dataset(get_system(name), trajectories=20, seed=0)
        x, u = torch.as_tensor(data.x.copy()), torch.as_tensor(data.u.copy())
        gen = torch.Generator().manual_seed(0)
        batch, m = plain.batch_size, plain.window
        rows = torch.randint(0, x.shape[0], (batch, 1), generator=gen)
        steps = torch.randint(0, x.shape[1] - m, (batch, 1), generator=gen) + torch.arange(m + 1)
        xw, uw = x[rows, steps], u[rows, steps]
        models = {}
        for label, config, maps in (("prior", prior, prior_maps(prior.model.prior)),
                                    ("no prior", plain, None)):  # fmt: skip
            torch.manual_seed(0)
            model = FLNet(x.shape[-1], data.dt, config.model, prior=maps)
            model.from_data_statistics(x, u)
            models[label] = _step(model, xw, uw, config)
        t = medians(models, args.rounds)
        print(
            f"{name}: batch {batch} x {m} steps; prior {1e3 * t['prior']:.1f} ms, no prior "
            f"{1e3 * t['no prior']:.1f} ms: {t['prior'] / t['no prior']:.2f}x"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
