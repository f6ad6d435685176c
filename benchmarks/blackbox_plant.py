"""A black box through ``--plant``: two MuJoCo arms, from a user's open-loop logs to a closed
loop, through flinn's CLI only, against the computed-torque law of MuJoCo's own model.

    PYTHONPATH=src python benchmarks/blackbox_plant.py CASE OUT [--max-minutes M0 M1]
        [--json RESULT.json]

CASE is ``reacher`` (``gymnasium:Reacher-v5``, gymnasium's arm, read as its two joints) or
``gravity_arm`` (``benchmarks/gravity_arm.py:GravityArm``, a MuJoCo model in a plant file:
two links under gravity). It writes the user's logs (OUT/logs.csv: 3 s open-loop runs under
a clipped multi-sine, ``trajectory,t,q1,q2,q1dot,q2dot,u1,u2``), then runs, printing each
command (P the poles, two per joint; the arm adds ``--x-eq 0.5 0.5 0 0``):

    flinn train --data logs.csv --out run0 [--max-minutes M0]
    flinn control --model run0 --plant SPEC --poles P --json control0.json
    flinn collect --model run0 --plant SPEC --targets 0 --dither-rms 0.02 --out closed.csv
    flinn train --init run0 --data closed.csv --out run1 [--max-minutes M1]
    flinn control --model run1 --plant SPEC --poles P --json control1.json

A step whose output exists is skipped, so a stopped run picks up where it was. Then it runs
the model-based law on the same plant, from the same 20 starts ``flinn control`` drew (the
middle half of the box), with the same poles and the same saturation (the model's training
input range): computed torque from MuJoCo's own model,
``u = G^-1 (M(q) v + c(q, qdot) - f_passive(qdot))`` with ``M`` from ``mj_fullM``, ``c``
``qfrc_bias``, ``f_passive`` ``qfrc_passive`` (the joints' damping) and ``G`` the gears, and
``v = K (z - z_eq)`` placed on the same discrete double-integrator chains as the learned
controller (:func:`flinn.feedback.place_gain`); and the same law frozen at the target (a
linear law). It writes the settled fractions, the median settling times and their ratios,
the offsets, the linear law's distance from the computed-torque loops and the trainings'
summaries of both rounds to ``--json``; ``--table`` prints that file's table
(docs/blackbox.md).

The Reacher's arm moves in the horizontal plane (no gravity) against joint damping 1 and
armature 1 (kg m^2 about each joint), which swamps its links: nearly a double integrator
per joint; actions are +-1 through gears of 200 N m.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flinn.data import Dataset
from flinn.plants import open_loop_data, plant_from_spec
from flinn.signals import MultiSine, MultiSineConfig

DT = 0.02  # both plants: Reacher-v5's timestep 0.01 s x frame skip 2; the arm's 10 x 2 ms
POLES = (-3.0, -4.0, -3.0, -4.0)  # 1/s, two per joint
TARGETS = ("0",)  # the identification round regulates to the origin
DITHER_RMS = "0.02"  # input units, about the logs' own excitation


@dataclass(frozen=True)
class Case:
    """One black box and its user's logs.

    Attributes:
        name: the result's name (``docs/results/blackbox/<name>.json``).
        plant: the ``--plant`` spec.
        start: half-widths of the open-loop runs' uniform starts ``(q1, q2, q1dot, q2dot)``.
        excitation: the multi-sine of each input, clipped to ``+-u_clip``.
        stops: ``|q1|, |q2|`` (rad) where a log is cut, short of the joints' stops.
        x_eq: a rest pose to regulate to besides the origin (``--x-eq``), or None.
    """

    name: str
    plant: str
    start: tuple[float, float, float, float]
    excitation: MultiSineConfig
    u_clip: float
    stops: tuple[float, float]
    x_eq: tuple[float, float, float, float] | None = None

    def mujoco(self) -> tuple[Any, Any]:
        """MuJoCo's own ``(MjModel, MjData)`` of the plant, for the computed-torque law."""
        import mujoco

        if self.plant.startswith("gymnasium:"):
            import gymnasium as gym

            env = gym.make(self.plant.partition(":")[2]).unwrapped
            env.reset(seed=0)
            return env.model, mujoco.MjData(env.model)
        from gravity_arm import GravityArm  # this folder's plant file

        arm = GravityArm()
        return arm.model, arm.data


#: Gymnasium's Reacher: three sines of 6-30 rad/s per input, amplitudes N(0.02, 0.02),
#: clipped to +-0.15 (30 N m), so that the damped arm shakes rather than spins; cut 0.3 rad
#: before the elbow's stop at 3 rad (where its constraint force acts).
REACHER = Case(
    "reacher",
    "gymnasium:Reacher-v5",
    (2.0, 2.0, 1.0, 1.0),
    MultiSineConfig(amplitude_mean=0.02, amplitude_std=0.02, freq_low=6, freq_high=30),
    0.15,
    (np.inf, 2.7),
)
#: The gravity arm (benchmarks/gravity_arm.py): 3-15 rad/s, amplitudes N(0.05, 0.05), clipped
#: to +-0.5; cut 0.2 rad before either stop; and the pose (0.5, 0.5) rad, held against
#: gravity, as a second target.
ARM = Case(
    "gravity_arm",
    str(Path(__file__).with_name("gravity_arm.py")) + ":GravityArm",
    (1.2, 2.0, 1.0, 1.0),
    MultiSineConfig(amplitude_mean=0.05, amplitude_std=0.05, freq_low=3, freq_high=15),
    0.5,
    (1.3, 2.3),
    x_eq=(0.5, 0.5, 0.0, 0.0),
)
CASES = {case.name: case for case in (REACHER, ARM)}


def logs(case: Case, count: int, duration: float, seed: int) -> Dataset:
    """Open-loop runs of ``case`` from uniform starts under its clipped multi-sine, each cut
    where a joint first passes its ``stops``."""
    plant = plant_from_spec(case.plant, dt=DT, seed=seed)
    rng = np.random.default_rng(seed)
    half = np.asarray(case.start)
    x0 = np.c_[
        rng.uniform(-half[:2], half[:2], (count, 2)), rng.uniform(-half[2:], half[2:], (count, 2))
    ]
    times = np.arange(round(duration / DT) + 1) * DT
    signal = MultiSine.sample(2 * count, duration, case.excitation, seed).sample_at(times).numpy()
    u = np.clip(signal.reshape(2, count, -1).transpose(1, 2, 0), -case.u_clip, case.u_clip)
    data = open_loop_data(plant, x0, u)
    xs, us = [], []
    for traj in data:
        far = np.flatnonzero((np.abs(traj.x[:, :2]) > np.asarray(case.stops)).any(axis=1))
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


def user_flow(
    case: Case, out: Path, trajectories: int, minutes: tuple[float, float] | None
) -> None:
    """The CLI steps of the module docstring, each skipped when its output exists;
    ``minutes``: the two trainings' wall-clock budgets (``--max-minutes``), None for none."""
    if not (out / "logs.csv").exists():
        data = logs(case, trajectories, 3.0, seed=0)
        data.to_csv(out / "logs.csv")
        print(f"wrote {out}/logs.csv: {data.num_trajectories} open-loop runs")
    poles = [str(p) for p in POLES]
    target = [] if case.x_eq is None else ["--x-eq", *(str(v) for v in case.x_eq)]
    budget = [[], []] if minutes is None else [["--max-minutes", f"{m:g}"] for m in minutes]
    if not _trained(out / "run0"):
        flinn("train", "--data", f"{out}/logs.csv", "--out", f"{out}/run0", *budget[0])
    if not (out / "control0.json").exists():
        flinn("control", "--model", f"{out}/run0", "--plant", case.plant, "--poles", *poles,
              *target, "--json", f"{out}/control0.json")  # fmt: skip
    if not (out / "closed.csv").exists():
        flinn("collect", "--model", f"{out}/run0", "--plant", case.plant, "--targets", *TARGETS,
              "--dither-rms", DITHER_RMS, "--out", f"{out}/closed.csv")  # fmt: skip
    if not _trained(out / "run1"):
        flinn("train", "--init", f"{out}/run0", "--data", f"{out}/closed.csv",
              "--out", f"{out}/run1", *budget[1])  # fmt: skip
    if not (out / "control1.json").exists():
        flinn("control", "--model", f"{out}/run1", "--plant", case.plant, "--poles", *poles,
              *target, "--json", f"{out}/control1.json")  # fmt: skip


def _trained(run: Path) -> bool:
    """``run`` is a run folder whose training has ended well (epochs, early stop or time budget)."""
    summary = run / "summary.json"
    if not summary.exists():
        return False
    return json.loads(summary.read_text()).get("stopped") in ("epochs", "early-stop", "time-budget")


class ComputedTorque:
    """The model-based law from MuJoCo's own model of the arm (module docstring).

    ``self(x)``: ``x`` ``(N, 4)`` = ``(q1, q2, q1dot, q2dot)`` (rad, rad/s) -> ``u`` ``(N, 2)``
    actions, clipped to ``(lo, hi)`` ``(2,)`` each; ``x_eq`` ``(4,)``: the rest pose held.
    The arm's joints are MuJoCo's first two coordinates; any others (Reacher's target) are
    put at 0, where they do not act on the arm. ``frozen``: the linear law instead, with
    ``M`` and ``c`` taken at the pose ``x_eq`` (gravity compensated there, not along the
    way): what the nonlinearity costs a law that ignores it.
    """

    def __init__(
        self,
        case: Case,
        lo: np.ndarray,
        hi: np.ndarray,
        x_eq: np.ndarray,
        dt: float = DT,
        frozen: bool = False,
    ) -> None:
        from flinn.brunovsky import block_brunovsky_zoh
        from flinn.feedback import place_gain

        self.dt = dt
        self.model, self.data = case.mujoco()
        self.gear = self.model.actuator_gear[:, 0].copy()
        a, b = block_brunovsky_zoh((2, 2), dt)
        self.K = place_gain((a, b), np.exp(np.asarray(POLES) * dt))  # (2, 4) on z
        self.lo, self.hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        self.x_eq = np.asarray(x_eq, dtype=float)
        self.frozen = frozen

    def __call__(self, x: object) -> np.ndarray:
        import mujoco

        x = np.asarray(x, dtype=np.float64)
        z = (x - self.x_eq)[:, [0, 2, 1, 3]]  # Brunovsky order: (q1, q1dot, q2, q2dot)
        v = z @ self.K.T  # (N, 2) joint accelerations, rad/s^2
        u = np.empty((len(x), 2))
        full = np.zeros((self.model.nv, self.model.nv))
        for i, row in enumerate(x):
            at = self.x_eq if self.frozen else row
            self.data.qpos[:], self.data.qvel[:] = 0.0, 0.0
            self.data.qpos[:2], self.data.qvel[:2] = at[:2], at[2:]
            mujoco.mj_forward(self.model, self.data)
            _full_inertia(self.model, self.data, full)
            bias = self.data.qfrc_bias[:2].copy()
            self.data.qvel[:2] = row[2:]
            mujoco.mj_forward(self.model, self.data)  # the damping at the actual speed
            torque = full[:2, :2] @ v[i] + bias - self.data.qfrc_passive[:2]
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


def measure(case: Case, run: Path, control_json: Path) -> dict:
    """Per scenario of ``flinn control``'s ``control_json`` (of ``run``), the learned law's
    results beside the computed-torque and the linear laws', from the same starts and with
    the same saturation.

    The learned loops are run again here (``run_control_benchmark``, as ``flinn control``
    runs them: the same starts, the same design), to compare trajectories: each law's
    ``deviation`` is the largest distance, over the 5 s and the states, from the
    computed-torque loop of the same start, in box widths (median and max over the starts).
    Settling alone does not tell a law that cancels the nonlinearity from one that ignores
    it; the distance from the exact design's own trajectory does."""
    from flinn.evaluation.closed_loop import simulate_closed_loop
    from flinn.evaluation.control_benchmark import (
        BenchmarkConfig,
        loop_metrics,
        run_control_benchmark,
    )
    from flinn.training import load_run

    bench = json.loads(control_json.read_text())
    lo, hi = (np.asarray(b, dtype=float) for b in bench["u_bounds"])
    x0 = np.asarray(bench["initial_states"])
    width = np.asarray(bench["box_width"])
    plant = plant_from_spec(case.plant, dt=DT)
    model = load_run(run).model.eval()
    config = BenchmarkConfig(poles=list(POLES), x_eq=case.x_eq, tracking=False)
    again = {sc.name: sc for sc in run_control_benchmark(model, plant, config).scenarios}

    def ratio(a: float | None, b: float | None) -> float | None:
        return None if a is None or b is None or b == 0 else a / b

    out = {}
    for name, entry in bench["scenarios"].items():
        x_eq = np.asarray(entry["x_target"])
        runs, summaries = {}, {}
        for frozen in (False, True):
            law = ComputedTorque(case, lo, hi, x_eq, frozen=frozen)
            runs[frozen] = simulate_closed_loop(plant, law, x0, 5.0, on_blowup="mark")
            metrics = loop_metrics(runs[frozen], x_eq, width, bench["radius_box_fraction"])
            summaries[frozen] = metrics.summary()
        learned = again[name].metrics["learned"].summary()
        for key in ("settled_fraction", "settling_time_median_s", "offset_max"):
            if learned[key] != entry["learned"][key]:  # the CLI's loops, repeated exactly
                raise RuntimeError(f"{name}: {key} {learned[key]} != flinn control's")
        exact = runs[False].x

        def deviation(x: np.ndarray, exact: np.ndarray = exact) -> dict:
            far = (np.abs(x - exact) / width).max(axis=(1, 2))  # (starts,)
            return {"median": float(np.median(far)), "max": float(np.max(far))}

        out[name] = {
            "x_target": entry["x_target"],
            "learned": {
                **_pick(entry["learned"]),
                "deviation": deviation(again[name].runs["learned"].x),
            },
            "computed_torque": _pick(summaries[False]),
            "linear_at_target": {**_pick(summaries[True]), "deviation": deviation(runs[True].x)},
            "settling_median_ratio": ratio(
                entry["learned"]["settling_time_median_s"],
                summaries[False]["settling_time_median_s"],
            ),
            "linear_settling_median_ratio": ratio(
                summaries[True]["settling_time_median_s"],
                summaries[False]["settling_time_median_s"],
            ),
        }
    return out


def training(out: Path) -> dict:
    """Per training (``run0``, ``run1``): why it stopped, its epochs, its best validation
    error, its training seconds, and the largest ``|v|`` the model's linearizing input took
    on its last epoch (``max_abs_v`` of metrics.jsonl): a model whose ``v`` runs to hundreds
    has scaled its linear part so that a controller placed on it saturates."""
    runs = {}
    for name in ("run0", "run1"):
        rows = [
            json.loads(line) for line in (out / name / "metrics.jsonl").read_text().splitlines()
        ]
        summary = json.loads((out / name / "summary.json").read_text())
        runs[name] = {
            "stopped": summary["stopped"],
            "epochs": len(rows),
            "best_validation_error": min(r["val_error"] for r in rows),
            "max_abs_v_last_epoch": rows[-1].get("max_abs_v"),
            "training_s": summary.get("seconds"),
        }
    return runs


def _pick(summary: dict) -> dict:
    keys = ("settled_fraction", "settling_time_median_s", "settling_time_max_s", "offset_max")
    return {k: summary[k] for k in keys}


LAW_NAMES = {
    "learned": "learned",
    "computed_torque": "computed torque",
    "linear_at_target": "linear at target",
}


def _two(value: float | None) -> str:
    """Two decimals, or "never" (a loop that never settles)."""
    return "never" if value is None else f"{value:.2f}"


def _distance(metrics: dict, law: str) -> str:
    """The deviation cell: median / max over the starts, box widths, of the linear law; "-"
    for the reference and for the learned law, whose integrator (two more poles, at -12 /s)
    makes its trajectories differ from the computed-torque design's by design, not by error
    (its distance is in the result file all the same)."""
    d = metrics.get("deviation")
    return "-" if d is None or law == "learned" else f"{d['median']:.3f} / {d['max']:.3f}"


def table(result: dict) -> str:
    """The markdown table of ``result`` that docs/blackbox.md quotes."""
    lines = [
        "| round | target | law | settled | median settling (s) | max (s) | median vs "
        "computed torque | offset max (box) | distance from computed torque's loops (box) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, label in (("round0", "logs"), ("round1", "+ collect")):
        for scenario, entry in result["rounds"][key].items():
            for law, name in LAW_NAMES.items():
                m = entry[law]
                ratio = {
                    "learned": _two(entry["settling_median_ratio"]),
                    "computed_torque": "1",
                    "linear_at_target": _two(entry["linear_settling_median_ratio"]),
                }[law]
                lines.append(
                    f"| {label} | {scenario} | {name} | {m['settled_fraction']:.0%} | "
                    f"{_two(m['settling_time_median_s'])} | {_two(m['settling_time_max_s'])} | "
                    f"{ratio} | {m['offset_max']:.1e} | {_distance(m, law)} |"
                )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("case", choices=sorted(CASES))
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
    parser.add_argument("--table", action="store_true", help="print --json's table and stop")
    args = parser.parse_args()
    if args.table:
        print(table(json.loads(args.json.read_text())))
        return
    args.out.mkdir(parents=True, exist_ok=True)
    case = CASES[args.case]
    user_flow(case, args.out, args.trajectories, args.max_minutes)
    result = {
        "plant": case.plant if case is REACHER else "benchmarks/gravity_arm.py:GravityArm",
        "poles_per_second": list(POLES),
        "starts": 20,
        "duration_s": 5.0,
        "settle_radius_box_fraction": 0.01,
        "max_minutes": args.max_minutes,
        "open_loop_trajectories": args.trajectories,
        "rounds": {
            f"round{r}": measure(case, args.out / f"run{r}", args.out / f"control{r}.json")
            for r in (0, 1)
        },
    }
    result["training"] = training(args.out)
    bench = json.loads((args.out / "control1.json").read_text())
    result["u_bounds"] = bench["u_bounds"]
    result["box_width"] = bench["box_width"]
    print(table(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
