"""Time to accuracy: the wall time and the optimizer steps until the validation error first
beats each stated bound, for ``TrainConfig()`` (the library's plain defaults, what
``flinn train --system c1`` ran before the recipes) and the system's recipe, trained one
after the other in this run on the system's paper training set (seed 0).

The validation error is the trainer's: mean ``|x_hat - x| / std_x``, open loop over the
validation trajectories held out of the training data. Prints; asserts nothing. Run:
``python benchmarks/bench_time_to_accuracy.py --system c1 --bounds 0.1 0.06 0.05``.
"""

from __future__ import annotations

import argparse
import time

import torch

from flinn.generation import simulate_dataset
from flinn.systems import get_system
from flinn.training import TrainConfig, train
from flinn.training.recipes import default_config


def first_times(
    system: str, config: TrainConfig, bounds: list[float], minutes: float
) -> tuple[dict[float, tuple[float, int]], float, int]:
    """``{bound: (seconds, steps)}`` where the validation error first fell below it, the best
    error and the epochs run, within ``minutes`` of training (or the config's epochs)."""
    spec = get_system(system)
    paper = spec.paper
    data = simulate_dataset(spec, paper.trajectories, paper.duration, paper.rate, seed=0)
    hits: dict[float, tuple[float, int]] = {}
    start = time.perf_counter()

    def on_epoch(epoch: int, val: float) -> None:
        for bound in bounds:
            if bound not in hits and val < bound:
                hits[bound] = (time.perf_counter() - start, (epoch + 1) * config.steps_per_epoch)

    guard = config.max_minutes if config.max_minutes is not None else minutes
    result = train(
        data,
        config.replace(max_minutes=min(guard, minutes)),
        default_state_weights=paper.state_weights,
        device="cpu",
        progress=False,
        log=lambda _msg: None,
        on_epoch=on_epoch,
    )
    return hits, result.best_validation_error, len(result.history)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", default="c1")
    parser.add_argument("--bounds", type=float, nargs="+", default=[0.1, 0.06, 0.05])
    parser.add_argument("--max-minutes", type=float, default=6.0, help="per training")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = [("TrainConfig()", TrainConfig()), (f"{args.system} recipe", None)]
    results = {}
    for name, config in rows:
        config = config or default_config(args.system)
        hits, best, epochs = first_times(args.system, config, args.bounds, args.max_minutes)
        results[name] = hits
        cells = "  ".join(
            f"< {b:g}: "
            + (f"{hits[b][0]:6.1f} s ({hits[b][1]:5d} steps)" if b in hits else "never")
            for b in args.bounds
        )
        print(f"{name:18s} best {best:.4f} in {epochs} epochs;  {cells}")
    plain, recipe = results.values()
    for bound in args.bounds:
        if bound in plain and bound in recipe:
            print(
                f"  to {bound:g}: the recipe takes {recipe[bound][0] / plain[bound][0]:.2f}x the "
                "wall time of TrainConfig()"
            )


if __name__ == "__main__":
    main()
