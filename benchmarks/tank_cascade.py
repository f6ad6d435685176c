"""Two pumps, four tanks, a two-input process plant for `--plant`: pump 1 fills h1, which
drains into h2; pump 2 fills h3, which drains into h4; h2 also drains into h4 (levels in m,
flows in m/s, each pump 0-2). The outputs are h2 and h4, the second state of each chain.

    flinn simulate --plant benchmarks/tank_cascade.py:TankCascade --duration 10 --out logs.csv
    flinn train --data logs.csv --plant benchmarks/tank_cascade.py:TankCascade --out run

At rest, h1 = h2 and 0.8 sqrt(h4) = 0.8 sqrt(h3) + 0.4 sqrt(h2): with h2 = 1 and h4 = 1.5,
h3 = 0.5252.
"""

import numpy as np


class TankCascade:
    dt = 0.05
    state_names = ("h1", "h2", "h3", "h4")
    state_box = ([0.2] * 4, [2.0] * 4)
    input_range = ([0.0, 0.0], [2.0, 2.0])

    def reset(self, x0):
        self.x = np.array(x0, dtype=float)
        return self.x.copy()

    def step(self, u):
        q = np.clip(np.asarray(u, dtype=float), 0.0, 2.0)
        for _ in range(10):
            r = 0.8 * np.sqrt(np.maximum(self.x, 0.0))
            dx = np.array([q[0] - r[0], r[0] - r[1], q[1] - r[2], r[2] + 0.5 * r[1] - r[3]])
            self.x = self.x + self.dt / 10 * dx
        return self.x.copy()
