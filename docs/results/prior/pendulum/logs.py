"""Open-loop logs of a plant: random starts in half its box, a clipped sum of four sines.

    PYTHONPATH=src python logs.py PLANT_SPEC RUNS SECONDS SEED OUT.npz
"""

import sys

import numpy as np

from flinn.plants import open_loop_data
from flinn.plants.spec import plant_from_spec


def logs(spec: str, n: int, seconds: float, seed: int, out: str) -> None:
    plant = plant_from_spec(spec)
    rng = np.random.default_rng(seed)
    low, high = (np.asarray(b, float) for b in plant.state_box)
    u_low, u_high = (np.asarray(b, float) for b in plant.input_range)
    x0 = rng.uniform(low / 2, high / 2, size=(n, len(low)))
    k = int(round(seconds / plant.dt)) + 1
    t = np.arange(k) * plant.dt
    u = np.zeros((n, k))
    for _ in range(4):
        f = rng.uniform(0.1, 2.0, size=(n, 1))
        phase = rng.uniform(0, 2 * np.pi, size=(n, 1))
        u += rng.uniform(0.2, 0.6, size=(n, 1)) * u_high[0] * np.sin(2 * np.pi * f * t + phase)
    data = open_loop_data(plant, x0, np.clip(u, u_low[0], u_high[0]))
    data.save(out)
    print(out, data.num_trajectories, data.dt)


if __name__ == "__main__":
    logs(sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
