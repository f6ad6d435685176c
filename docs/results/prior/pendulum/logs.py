"""Open-loop logs of a plant: random starts in half the box, a clipped multi-sine."""
import sys
import numpy as np
import flinn
from flinn.plants import as_plant, open_loop_data


def logs(spec, n, seconds, seed, out):
    from flinn.plants.spec import plant_from_spec
    plant = plant_from_spec(spec)
    rng = np.random.default_rng(seed)
    low, high = (np.asarray(b, float) for b in plant.state_box)
    ulo, uhi = (np.asarray(b, float) for b in plant.input_range)
    x0 = rng.uniform(low / 2, high / 2, size=(n, len(low)))
    k = int(round(seconds / plant.dt)) + 1
    t = np.arange(k) * plant.dt
    u = np.zeros((n, k))
    for _ in range(4):
        f = rng.uniform(0.1, 2.0, size=(n, 1)); ph = rng.uniform(0, 2 * np.pi, size=(n, 1))
        u += rng.uniform(0.2, 0.6, size=(n, 1)) * uhi[0] * np.sin(2 * np.pi * f * t + ph)
    u = np.clip(u, ulo[0], uhi[0])
    data = open_loop_data(plant, x0, u)
    data.save(out)
    print(out, data.num_trajectories, data.dt)

if __name__ == "__main__":
    logs(sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
