"""A user's plant file for the tests of ``--plant path/to/file.py:NAME``."""

import numpy as np


class Pendulum:
    """theta'' = -sin(theta) - 0.2 theta' + u, forward Euler with 10 substeps per period."""

    dt = 0.05
    state_names = ("theta", "omega")
    state_box = ([-1.0, -1.0], [1.0, 1.0])
    input_range = ([-2.0], [2.0])

    def reset(self, x0):
        self.x = np.array(x0, dtype=float)
        return self.x.copy()

    def step(self, u):
        u = float(np.clip(u[0], -2.0, 2.0))
        for _ in range(10):
            th, om = self.x
            self.x = self.x + 0.005 * np.array([om, -np.sin(th) - 0.2 * om + u])
        return self.x.copy()


class Batched(Pendulum):
    batched = True

    def step(self, u):
        th, om = self.x[:, 0], self.x[:, 1]
        self.x = np.stack([th + 0.05 * om, om + 0.05 * (-np.sin(th) - 0.2 * om + u[:, 0])], 1)
        return self.x.copy()


def broken():
    return object()
