"""Two coupled tanks, a process plant flinn was never told, through ``--plant`` alone.

    flinn simulate --plant benchmarks/two_tanks.py:TwoTanks --duration 10 --out logs.csv
    flinn train --data logs.csv --plant benchmarks/two_tanks.py:TwoTanks --out RUN
    flinn control --model RUN --plant benchmarks/two_tanks.py:TwoTanks --x-eq 1 1 ...
    PYTHONPATH=src python benchmarks/two_tanks.py --measure RUN [--json F]

The plant: a pump fills the upper tank, which drains into the lower one through an orifice,
``h1' = q - 0.8 sqrt(h1)``, ``h2' = 0.8 sqrt(h1) - 0.8 sqrt(h2)`` (levels in m, flows in
m/s), the flow ``0 <= q <= 2``. Its levels are never 0 (the box is 0.2-2 m), so the origin
is no equilibrium, and at a level ``h`` it rests with ``h1 = h2 = h`` and ``q = 0.8
sqrt(h)``. The time constant at 1 m is about 2.5 s, slow beside the pump's range.

``--measure`` runs RUN's learned law (integrating the output its training chose: h2,
inferred from the logs, where flinn took the first state, h1, before 2026-12-22), the same
model integrating h1, and the exact feedback linearization of these equations (output h2,
relative degree 2, with the same integral action). Each runs with poles -1, -1.5 /s and
with flinn control's default -2, -2.5 /s, from the same 20 starts in half the box around
``x_eq = (1, 1)``, the flow saturated to its range, for 10 s; settled = within 1 % of the
box width and staying there, as in ``flinn control``. ``--json F`` writes the table
(``{"header", "rows"}``, docs/refresh.py's format).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

RATE = 0.8  # orifice coefficient, m^0.5 / s
Q_MAX = 2.0  # the pump's largest flow, m / s
X_EQ = (1.0, 1.0)
#: Slow poles within what the pump's range delivers, and flinn control's default for a
#: plant it does not know (-2, -2.5 /s for two states).
POLE_SETS = ((-1.0, -1.5), (-2.0, -2.5))


class TwoTanks:
    """The plant, as a user's plant file gives it (see the module docstring)."""

    dt = 0.05
    state_names = ("h1", "h2")
    state_box = ([0.2, 0.2], [2.0, 2.0])
    input_range = ([0.0], [Q_MAX])

    def reset(self, x0):  # noqa: ANN001, ANN201
        self.x = np.array(x0, dtype=float)
        return self.x.copy()

    def step(self, u):  # noqa: ANN001, ANN201
        q = float(np.clip(u[0], 0.0, Q_MAX))
        for _ in range(10):  # explicit Euler, 10 substeps of dt / 10
            out1, out2 = RATE * np.sqrt(np.maximum(self.x, 0.0))
            self.x = self.x + self.dt / 10 * np.array([q - out1, out1 - out2])
        return self.x.copy()


def equations():  # noqa: ANN201
    """The tanks' own equations as a :class:`~flinn.systems.FunctionSystem`."""
    import torch

    from flinn.systems import FunctionSystem

    def f(x: torch.Tensor) -> torch.Tensor:
        out1, out2 = (RATE * torch.sqrt(x.clamp(min=1e-9))).unbind(1)
        return torch.stack([-out1, out1 - out2], dim=1)

    def g(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.ones_like(x[:, 0]), torch.zeros_like(x[:, 0])], dim=1)

    return FunctionSystem(f, g, dim=2, names=TwoTanks.state_names, box=TwoTanks.state_box)


def measure(run: Path, poles: tuple[float, float], duration: float = 10.0) -> dict:
    """The learned and the exact laws on the tanks with ``poles`` (1/s; see the module
    docstring), as a table."""
    from flinn.evaluation.closed_loop import simulate_closed_loop
    from flinn.evaluation.control_benchmark import loop_metrics
    from flinn.feedback import AnalyticController
    from flinn.plants import plant_from_spec
    from flinn.training import load_run

    model = load_run(run).model.eval()
    plant = plant_from_spec(f"{__file__}:TwoTanks", dt=model.dt)
    low, high = (np.asarray(b, dtype=float) for b in TwoTanks.state_box)
    x_eq = np.asarray(X_EQ)
    limit = (0.0, Q_MAX)
    design = {"poles_per_second": list(poles), "x_eq": X_EQ, "u_limit": limit}
    learned = model.controller(**design)
    own = TwoTanks.state_names[int(learned.outputs[0])]
    laws = {f"learned (integrates {own}, the run's output)": learned}
    if own != "h1":
        laws["learned (integrates h1)"] = model.controller(**design, outputs=(0,))
    exact = AnalyticController(equations(), model.dt, **design, integral=True, output=1)
    laws["exact FL (integrates h2)"] = exact
    rng = np.random.default_rng(0)
    x0 = np.clip(x_eq + rng.uniform(0.5 * (low - x_eq), 0.5 * (high - x_eq), (20, 2)), low, high)
    rows = []
    for name, law in laws.items():
        res = simulate_closed_loop(plant, law, x0, duration, on_blowup="mark")
        s = loop_metrics(res, x_eq, high - low, 0.01).summary()
        times = [
            "never" if t is None else round(t, 3)
            for t in (s["settling_time_median_s"], s["settling_time_max_s"])
        ]
        print(f"{name:20s} settled {s['settled_fraction']:.0%}, median {times[0]} s, "
              f"max {times[1]} s, offset max {s['offset_max']:.3g} box")  # fmt: skip
        rows.append([f"{poles[0]:g}, {poles[1]:g}", name, s["settled_fraction"], *times])
        rows[-1].append(s["offset_max"])
    header = ["poles (1/s)", "law", "settled", "settling median (s)", "settling max (s)"]
    return {"header": [*header, "offset max (box)"], "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--measure", type=Path, required=True, help="a trained run")
    parser.add_argument("--json", type=Path, help="write the table here")
    args = parser.parse_args()
    tables = [measure(args.measure, poles) for poles in POLE_SETS]
    table = {"header": tables[0]["header"], "rows": [r for t in tables for r in t["rows"]]}
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
