"""A black box through ``--plant``: MuJoCo's Reacher-v5 arm, from a user's open-loop logs to
a closed loop, through flinn's CLI only, against the computed-torque law of MuJoCo's own model.

    PYTHONPATH=src python benchmarks/blackbox_plant.py OUT_FOLDER [--json RESULT.json]

It writes the user's logs (OUT_FOLDER/logs.csv: 3 s open-loop runs under a clipped
multi-sine, ``trajectory,t,q1,q2,q1dot,q2dot,u1,u2``), then runs, printing each command:

    flinn train --data logs.csv --out run0                          (default options)
    flinn control --model run0 --plant gymnasium:Reacher-v5 --poles P --json control0.json
    flinn collect --model run0 --plant gymnasium:Reacher-v5 --targets T --dither-rms D \\
        --out closed.csv                                            (one identification round)
    flinn train --init run0 --data closed.csv --out run1
    flinn control --model run1 --plant gymnasium:Reacher-v5 --poles P --json control1.json

A step whose output exists is skipped, so a stopped run picks up where it was. Then it runs
the model-based law on the same environment, from the same 20 starts ``flinn control`` drew
(the middle half of the box), with the same poles and the same saturation (the model's
training input range): computed torque from MuJoCo's own model,
``u = G^-1 (M(q) v + c(q, qdot) - f_passive(qdot))`` with ``M`` from ``mj_fullM``, ``c``
``qfrc_bias``, ``f_passive`` ``qfrc_passive`` (the joints' damping) and ``G`` the gears, and
``v = K (z - z_eq)`` placed on the same discrete double-integrator chains as the learned
controller (:func:`flinn.feedback.place_gain`). It writes the settled fractions, the median
settling times and their ratio, and the offsets of both rounds to ``--json``.

The Reacher's arm moves in the horizontal plane (no gravity) against joint damping 1 and
armature 1 (kg m^2 about each joint): nearly a double integrator per joint, with a
configuration-dependent inertia coupling; actions are +-1 through gears of 200 N m.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from flinn.data import Dataset
from flinn.plants import open_loop_data, plant_from_spec
from flinn.signals import MultiSine, MultiSineConfig

PLANT = "gymnasium:Reacher-v5"
DT = 0.02  # Reacher-v5: timestep 0.01 s, frame skip 2
POLES = (-3.0, -4.0, -3.0, -4.0)  # 1/s, two per joint
#: The excitation: three sines of 6-30 rad/s per input, amplitudes N(0.02, 0.02), clipped
#: to +-0.15 (30 N m): fast enough that the damped arm shakes rather than spins.
EXCITATION = MultiSineConfig(amplitude_mean=0.02, amplitude_std=0.02, freq_low=6, freq_high=30)
U_CLIP = 0.15
ELBOW_LIMIT = 2.7  # rad: logs are cut before the elbow reaches its stop at 3 rad
TARGETS = ("0",)  # the identification round regulates to the origin
DITHER_RMS = "0.02"  # input units, as the logs' own excitation


def logs(count: int, duration: float, seed: int) -> Dataset:
    """Open-loop runs from ``|q| <= 2`` rad, ``|qdot| <= 1`` rad/s under the clipped
    multi-sine, each cut before the elbow comes within 0.3 rad of its stop (where the joint
    limit's constraint force acts)."""
    plant = plant_from_spec(PLANT, dt=DT, seed=seed)
    rng = np.random.default_rng(seed)
    x0 = np.c_[rng.uniform(-2, 2, (count, 2)), rng.uniform(-1, 1, (count, 2))]
    times = np.arange(round(duration / DT) + 1) * DT
    signal = MultiSine.sample(2 * count, duration, EXCITATION, seed).sample_at(times).numpy()
    u = np.clip(signal.reshape(2, count, -1).transpose(1, 2, 0), -U_CLIP, U_CLIP)
    data = open_loop_data(plant, x0, u)
    xs, us = [], []
    for traj in data:
        far = np.flatnonzero(np.abs(traj.x[:, 1]) > ELBOW_LIMIT)
        end = int(far[0]) if far.size else len(traj.x)
        if end >= 12:
            xs.append(traj.x[:end])
            us.append(traj.u[:end])
    return Dataset(xs, us, data.dt, None, data.state_names, metadata=data.metadata)


def flinn(*args: str) -> None:
    """Run ``flinn ARGS`` as a user would (one torch thread), echoing the command."""
    print("$ flinn " + " ".join(args), flush=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-m", "flinn", *args, "--threads", "1"], check=True, env=env)


def user_flow(out: Path, trajectories: int, minutes: tuple[float, float] | None) -> None:
    """The CLI steps of the module docstring, each skipped when its output exists;
    ``minutes``: the two trainings' wall-clock budgets (``--max-minutes``), None for none."""
    if not (out / "logs.csv").exists():
        data = logs(trajectories, 3.0, seed=0)
        data.to_csv(out / "logs.csv")
        print(f"wrote {out}/logs.csv: {data.num_trajectories} open-loop runs")
    poles = [str(p) for p in POLES]
    budget = [[], []] if minutes is None else [["--max-minutes", f"{m:g}"] for m in minutes]
    if not (out / "run0" / "model.safetensors").exists():
        flinn("train", "--data", f"{out}/logs.csv", "--out", f"{out}/run0", *budget[0])
    if not (out / "control0.json").exists():
        flinn("control", "--model", f"{out}/run0", "--plant", PLANT, "--poles", *poles,
              "--json", f"{out}/control0.json")  # fmt: skip
    if not (out / "closed.csv").exists():
        flinn("collect", "--model", f"{out}/run0", "--plant", PLANT, "--targets", *TARGETS,
              "--dither-rms", DITHER_RMS, "--out", f"{out}/closed.csv")  # fmt: skip
    if not (out / "run1" / "model.safetensors").exists():
        flinn("train", "--init", f"{out}/run0", "--data", f"{out}/closed.csv",
              "--out", f"{out}/run1", *budget[1])  # fmt: skip
    if not (out / "control1.json").exists():
        flinn("control", "--model", f"{out}/run1", "--plant", PLANT, "--poles", *poles,
              "--json", f"{out}/control1.json")  # fmt: skip


class ComputedTorque:
    """The model-based law from MuJoCo's own model of the Reacher (module docstring).

    ``self(x)``: ``x`` ``(N, 4)`` = ``(q1, q2, q1dot, q2dot)`` (rad, rad/s) -> ``u`` ``(N, 2)``
    actions, clipped to ``(lo, hi)`` ``(2,)`` each.
    """

    def __init__(self, poles_s: tuple[float, ...], lo: np.ndarray, hi: np.ndarray) -> None:
        import gymnasium as gym
        import mujoco

        from flinn.brunovsky import block_brunovsky_zoh
        from flinn.feedback import place_gain

        self.dt = DT
        self.env = gym.make("Reacher-v5").unwrapped
        self.env.reset(seed=0)
        self.model, self.data = self.env.model, mujoco.MjData(self.env.model)
        self.gear = self.model.actuator_gear[:, 0].copy()
        a, b = block_brunovsky_zoh((2, 2), DT)
        self.K = place_gain((a, b), np.exp(np.asarray(poles_s) * DT))  # (2, 4) on z
        self.lo, self.hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        self.x_eq = np.zeros(4)

    def __call__(self, x: object) -> np.ndarray:
        import mujoco

        x = np.asarray(x, dtype=np.float64)
        z = (x - self.x_eq)[:, [0, 2, 1, 3]]  # Brunovsky order: (q1, q1dot, q2, q2dot)
        v = z @ self.K.T  # (N, 2) joint accelerations, rad/s^2
        u = np.empty((len(x), 2))
        full = np.zeros((self.model.nv, self.model.nv))
        for i, row in enumerate(x):
            self.data.qpos[:2], self.data.qvel[:2] = row[:2], row[2:]
            self.data.qpos[2:], self.data.qvel[2:] = 0.0, 0.0
            mujoco.mj_forward(self.model, self.data)
            _full_inertia(self.model, self.data, full)
            torque = full[:2, :2] @ v[i] + self.data.qfrc_bias[:2] - self.data.qfrc_passive[:2]
            u[i] = torque / self.gear
        return np.clip(u, self.lo, self.hi)


def _full_inertia(model: object, data: object, out: np.ndarray) -> None:
    """``M(q)`` ``(nv, nv)`` into ``out``: ``mj_fullM`` takes ``data`` from MuJoCo 4 on,
    the sparse ``data.qM`` before."""
    import mujoco

    try:
        mujoco.mj_fullM(model, data, out)
    except TypeError:
        mujoco.mj_fullM(model, out, data.qM)


def measure(control_json: Path) -> dict:
    """The learned law's results from ``flinn control`` beside the computed-torque law's,
    from the same starts and with the same saturation."""
    from flinn.evaluation.closed_loop import simulate_closed_loop
    from flinn.evaluation.control_benchmark import loop_metrics

    bench = json.loads(control_json.read_text())
    learned = bench["scenarios"]["origin"]["learned"]
    lo, hi = (np.asarray(b, dtype=float) for b in bench["u_bounds"])
    x0 = np.asarray(bench["initial_states"])
    width = np.asarray(bench["box_width"])
    plant = plant_from_spec(PLANT, dt=DT)
    res = simulate_closed_loop(plant, ComputedTorque(POLES, lo, hi), x0, 5.0, on_blowup="mark")
    exact = loop_metrics(res, np.zeros(4), width, bench["radius_box_fraction"]).summary()

    def ratio(a: float | None, b: float | None) -> float | None:
        return None if a is None or b is None or b == 0 else a / b

    return {
        "learned": _pick(learned),
        "computed_torque": _pick(exact),
        "settling_median_ratio": ratio(
            learned["settling_time_median_s"], exact["settling_time_median_s"]
        ),
    }


def _pick(summary: dict) -> dict:
    keys = ("settled_fraction", "settling_time_median_s", "settling_time_max_s", "offset_max")
    return {k: summary[k] for k in keys}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("out", type=Path)
    parser.add_argument("--trajectories", type=int, default=600)
    parser.add_argument(
        "--max-minutes",
        type=float,
        nargs=2,
        metavar=("FIRST", "INIT"),
        help="wall-clock budgets of the two trainings (default: none, flinn's epochs)",
    )
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    user_flow(args.out, args.trajectories, args.max_minutes)
    result = {
        "plant": PLANT,
        "poles_per_second": list(POLES),
        "starts": 20,
        "duration_s": 5.0,
        "settle_radius_box_fraction": 0.01,
        "max_minutes": args.max_minutes,
        "open_loop_trajectories": args.trajectories,
        "rounds": {f"round{r}": measure(args.out / f"control{r}.json") for r in (0, 1)},
    }
    bench = json.loads((args.out / "control1.json").read_text())
    result["u_bounds"] = bench["u_bounds"]
    result["box_width"] = bench["box_width"]
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
