"""Gymnasium's Pendulum-v1 through ``--plant``: open-loop logs, a model, one identification
round, and the closed loop, as a user of a black-box simulator would run them.

    PYTHONPATH=src python benchmarks/pendulum_plant.py OUT_FOLDER
    PYTHONPATH=src python benchmarks/pendulum_plant.py OUT_FOLDER --measure RUN [--json F]

The first writes OUT_FOLDER/logs.npz (open loop) and OUT_FOLDER/train.toml, then prints the
commands to run (train, control, collect, train --init, control). The second runs RUN's
learned controller and the exact feedback linearization of the pendulum's own equations
(``theta'' = 15 sin(theta) + 3 u``) side by side on the environment, from the same 20
starts in half the box and in a tenth of it, poles -3, -4 /s, torque saturated at +-2 N m,
and prints settled fraction and settling times (1 % of the box width, as flinn control);
``--json F`` also writes them as a table (``{"header", "rows"}``, docs/refresh.py's format).

Pendulum-v1 steps at 0.05 s, the torque is limited to +-2 N m, and gravity needs
5 sin(theta) N m: beyond 0.41 rad from upright no torque holds it, so loops from far out
must swing; flinn control starts within half the box
(abs(theta) <= pi / 2, abs(theta_dot) <= 4 rad/s).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from flinn.data import Dataset
from flinn.plants import open_loop_data, plant_from_spec
from flinn.signals import MultiSine, MultiSineConfig

CONFIG = """# Pendulum-v1: windows of up to 20 samples (1 s), the one-step term for control.
epochs = {epochs}
window = 20
curriculum = [5, 10]
curriculum_epochs = 3
[loss]
a5 = 1.0
"""


def logs(count: int, duration: float, seed: int) -> Dataset:
    """Open-loop runs from |theta| <= 1.5, |theta_dot| <= 3 under a clipped multi-sine,
    each cut before it comes within 0.5 rad of the wrap at +-pi (where theta jumps)."""
    plant = plant_from_spec("gymnasium:Pendulum-v1", dt=0.05, seed=seed)
    rng = np.random.default_rng(seed)
    x0 = np.c_[rng.uniform(-1.5, 1.5, count), rng.uniform(-3, 3, count)]
    steps = round(duration / 0.05)
    times = np.arange(steps + 1) * 0.05
    excitation = MultiSine.sample(count, duration, MultiSineConfig(amplitude_mean=1.5), seed)
    u = np.clip(excitation.sample_at(times).numpy(), -2.0, 2.0)
    data = open_loop_data(plant, x0, u)
    xs, us = [], []
    for traj in data:
        far = np.flatnonzero(np.abs(traj.x[:, 0]) > math.pi - 0.5)
        end = int(far[0]) if far.size else len(traj.x)
        if end >= 12:
            xs.append(traj.x[:end])
            us.append(traj.u[:end])
    return Dataset(xs, us, data.dt, None, data.state_names, metadata=data.metadata)


def measure(run: Path, poles: tuple[float, float] = (-3.0, -4.0)) -> dict:
    """The learned and the exact law on Pendulum-v1 (see the module docstring), as a table."""
    import torch

    from flinn.evaluation.closed_loop import simulate_closed_loop
    from flinn.evaluation.control_benchmark import loop_metrics
    from flinn.feedback import AnalyticController, poles_from_continuous
    from flinn.systems import FunctionSystem
    from flinn.training import load_run

    def f(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([x[:, 1], 15.0 * torch.sin(x[:, 0])], dim=1)

    def g(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.zeros_like(x[:, 0]), torch.full_like(x[:, 0], 3.0)], dim=1)

    model = load_run(run).model.eval()
    plant = plant_from_spec("gymnasium:Pendulum-v1", dt=model.dt)
    low, high = plant.state_box
    width = high - low
    discrete = poles_from_continuous(list(poles), model.dt)
    exact = FunctionSystem(f, g, dim=2, name="pendulum-equations")
    laws = {
        "learned": model.controller(poles=discrete, u_limit=2.0),
        "exact FL (integral)": AnalyticController(
            exact, model.dt, poles=discrete, u_limit=2.0, integral=True
        ),
        "exact FL": AnalyticController(exact, model.dt, poles=discrete, u_limit=2.0),
    }
    rows = []
    for fraction in (0.5, 0.1):
        x0 = np.random.default_rng(0).uniform(-0.5, 0.5, (20, 2)) * width * fraction
        for name, law in laws.items():
            res = simulate_closed_loop(plant, law, x0, 5.0, on_blowup="mark")
            s = loop_metrics(res, np.zeros(2), width, 0.01).summary()
            print(
                f"starts in {fraction:g} of the box, {name:20s} settled "
                f"{s['settled_fraction']:.0%}, median {s['settling_time_median_s']} s, "
                f"max {s['settling_time_max_s']} s, offset max {s['offset_max']:.3g} box"
            )
            times = [
                "never" if t is None else t
                for t in (s["settling_time_median_s"], s["settling_time_max_s"])
            ]
            rows.append([fraction, name, s["settled_fraction"], *times, s["offset_max"]])
    header = ["starts in (share of the box)", "law", "settled", "settling median (s)"]
    return {"header": [*header, "settling max (s)", "offset max (box)"], "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("out", type=Path)
    parser.add_argument("--trajectories", type=int, default=1000)
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--measure", type=Path, help="a trained run to measure")
    parser.add_argument("--json", type=Path, help="with --measure: write the table here")
    args = parser.parse_args()
    if args.measure is not None:
        table = measure(args.measure)
        if args.json is not None:
            args.json.write_text(json.dumps(table, indent=1) + "\n", encoding="utf-8")
        return
    args.out.mkdir(parents=True, exist_ok=True)
    data = logs(args.trajectories, 2.0, seed=0)
    data.save(args.out / "logs.npz")
    (args.out / "train.toml").write_text(CONFIG.format(epochs=args.epochs))
    print(f"{data.num_trajectories} trajectories, {sum(len(t.x) for t in data)} samples")
    o = args.out
    print(f"flinn train --data {o}/logs.npz --config {o}/train.toml --out {o}/run")
    print(f"flinn control --model {o}/run --plant gymnasium:Pendulum-v1 --json {o}/control0.json")
    print(
        f"flinn collect --model {o}/run --plant gymnasium:Pendulum-v1 --targets 0 "
        f"--start-fraction 0.5 --dither-rms 0.3 --out {o}/closed.npz"
    )
    print(f"flinn train --init {o}/run --data {o}/closed.npz --out {o}/run-r1 --epochs 20")
    print(
        f"flinn control --model {o}/run-r1 --plant gymnasium:Pendulum-v1 --json {o}/control1.json"
    )


if __name__ == "__main__":
    main()
