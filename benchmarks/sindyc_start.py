"""A SINDYc start for a system's recipe (issue 24, item 2: "a start from the linearizing
coordinates of a SINDYc model fitted to the same data (data only, no true f)");
docs/fixed_point.md, section 5.

    PYTHONPATH=src python benchmarks/sindyc_start.py WORK SEED [--max-minutes M] [--system S]
    PYTHONPATH=src python benchmarks/sindyc_start.py --table WORK RESULT.json SEED [SEED ...]

Per seed, in WORK (one torch thread; S is ``c2`` unless ``--system`` says otherwise):

1. S's default data for the seed (what ``flinn train --system S --seed SEED`` trains on),
   split as the trainer splits it (``Dataset.split(0.2, SEED)``);
2. SINDYc fitted on the training split alone, at each threshold of :data:`THRESHOLDS` (the
   library of flinn's ``sindyc-fl`` peer:
   :func:`flinn.evaluation.peers.sindyc_control.fit_control_model`, a cubic library with one
   Fourier frequency and its products; STLSQ at that threshold);
3. each model written as a prior file, ``WORK/sindyc-SEED-T.py:MODEL``, with its library's
   powers and its coefficients as literals, so the prior's recorded SHA-256 covers them;
4. each start alone, ``WORK/start-SEED-T``: the configuration of step 6 for one epoch at a
   learning rate of 1e-30, so no weight moves (the corrections start at zero); a model
   whose phi the prior check refuses (Newton does not invert it on the training states), or
   whose start's rollout blows up, is skipped (and the seed stops if none is left);
5. the threshold whose start has the lowest validation error (the trainer's split: the
   selection set) is chosen;
6. S's recipe from the chosen prior, ``prior_weight = 0`` (nothing holds the corrections to
   zero), with the three settings that kept C2's exact start in section 3
   (``model.rate_scale = 1``, the learning rate / 10, ``window = 400``, curriculum 10 and 25
   kept), under a wall-clock budget, into ``WORK/sindyc-SEED``;
7. the chosen start and the trained model evaluated with ``flinn evaluate`` on the 50 fresh
   test trajectories of docs/results/defaults (``flinn simulate --system S --trajectories
   50 --seed 1000``), ``WORK/eval-{start,sindyc}-SEED.json``.

``--table`` writes each seed's row (the chosen threshold, the SINDYc fits' seconds over all
thresholds, every start's and the trained model's validation error on the trainer's split,
the selection set, and the training's epochs and seconds) and copies the evaluations beside
the result file.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import torch

from flinn.data import Dataset
from flinn.errors import ConfigError, TrainingDiverged
from flinn.evaluation.peers.sindyc_control import CONTROL_LIBRARY, fit_control_model
from flinn.generation import simulate_dataset
from flinn.systems import get_system
from flinn.training import TrainConfig, train
from flinn.training.recipes import default_config

THRESHOLDS = (0.0, 0.01, 0.05)  # STLSQ's; 0: plain least squares (sindyc-fl's own setting)
TEST_SEED = 1000
VALIDATION_FRACTION = 0.2  # TrainConfig's, which the C2 recipe keeps

PRIOR_FILE = '''"""SINDYc fitted on a training split of seed {seed} (sindyc_start.py)."""

import numpy as np

from flinn.evaluation.peers.sindyc import AffineFeatures
from flinn.evaluation.peers.sindyc_control import IdentifiedSystem

FEATURES = AffineFeatures(
    powers_f=np.array({powers_f}, dtype=np.int64),
    powers_g=np.array({powers_g}, dtype=np.int64),
    fourier={fourier},
    powers_p={powers_p},
)
COEFFICIENTS = np.array({coefficients})
BOX = ({low}, {high})


def MODEL() -> IdentifiedSystem:  # noqa: N802 (the name --prior gives)
    return IdentifiedSystem(FEATURES, COEFFICIENTS, 1, BOX, (0,), {names})
'''


def write_prior(train_split: Dataset, path: Path, seed: int, threshold: float) -> float:
    """Fit SINDYc on ``train_split`` and write it as a prior file; returns the fit's seconds."""
    fit = fit_control_model(train_split, {**CONTROL_LIBRARY, "threshold": threshold})
    system, features = fit.system, fit.system.features
    p = features.powers_p
    path.write_text(
        PRIOR_FILE.format(
            seed=seed,
            powers_f=features.powers_f.tolist(),
            powers_g=features.powers_g.tolist(),
            fourier=features.fourier,
            powers_p="None" if p is None else f"np.array({p.tolist()}, dtype=np.int64)",
            coefficients=repr(system.coefficients.tolist()),
            low=list(system.initial_box[0]),
            high=list(system.initial_box[1]),
            names=tuple(system.state_names),
        )
    )
    return fit.seconds


def start_config(prior: str, max_minutes: float | None, system: str = "c2") -> TrainConfig:
    """``system``'s recipe from ``prior`` with section 3's settings (module docstring, step 6)."""
    config = default_config(system)
    # input_hold "zoh": the hold these results were made with (a prior run now ramps v).
    model = dataclasses.replace(config.model, prior=prior, rate_scale=1.0, input_hold="zoh")
    loss = dataclasses.replace(config.loss, prior_weight=0.0)
    return config.replace(
        model=model,
        loss=loss,
        learning_rate=config.learning_rate / 10,
        window=400,
        curriculum=(10, 25),
        max_minutes=max_minutes,
    )


def flinn(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "flinn", *args, "--threads", "1"], check=True)


def run_seed(
    work: Path,
    seed: int,
    max_minutes: float | None,
    trajectories: int | None = None,
    system: str = "c2",
) -> None:
    """Steps 1-7 of the module docstring for one seed (each skipped when its output exists);
    ``trajectories``: fewer than the default data's, for a smoke test."""
    torch.set_num_threads(1)
    work.mkdir(parents=True, exist_ok=True)
    data = simulate_dataset(get_system(system), trajectories, seed=seed)
    train_split, _ = data.split(VALIDATION_FRACTION, seed)
    fit_file = work / f"fit-{seed}.json"
    record = json.loads(fit_file.read_text()) if fit_file.exists() else {"starts": {}}
    for threshold in THRESHOLDS:
        key = f"{threshold:g}"
        if key in record["starts"]:
            continue
        prior = work / f"sindyc-{seed}-{key}.py"
        seconds = write_prior(train_split, prior, seed, threshold)
        entry: dict = {"fit_seconds": seconds, "prior": f"{prior}:MODEL"}
        try:
            start = train(data, _start(start_config(entry["prior"], None, system)),
                          work / f"start-{seed}-{key}", progress=False)  # fmt: skip
            entry["validation_error"] = start.initial_validation_error
        except (ConfigError, TrainingDiverged) as exc:  # refused, or its rollout blew up
            entry["refused"] = str(exc)
        record["starts"][key] = entry
        fit_file.write_text(json.dumps(record, indent=1) + "\n")
    usable = {k: v for k, v in record["starts"].items() if "validation_error" in v}
    if not usable:
        print(f"seed {seed}: no usable SINDYc start (see {fit_file})")
        return
    chosen = min(usable, key=lambda k: usable[k]["validation_error"])
    record["chosen"] = chosen
    fit_file.write_text(json.dumps(record, indent=1) + "\n")
    run = work / f"sindyc-{seed}"
    if not (run / "summary.json").exists() or "running" in (run / "summary.json").read_text():
        config = start_config(usable[chosen]["prior"], max_minutes, system)
        train(data, config, run, progress=False)
    test = work / "test.npz"
    if not test.exists():
        flinn("simulate", "--system", system, "--trajectories", "50", "--seed", str(TEST_SEED),
              "--out", str(test))  # fmt: skip
    for name, folder in (("start", f"start-{seed}-{chosen}"), ("sindyc", f"sindyc-{seed}")):
        out = work / f"eval-{name}-{seed}.json"
        if not out.exists():
            flinn("evaluate", "--model", str(work / folder), "--data", str(test),
                  "--json", str(out))  # fmt: skip


def _start(config: TrainConfig) -> TrainConfig:
    """``config`` for one epoch at a learning rate of 1e-30: the start, evaluated."""
    return config.replace(epochs=1, learning_rate=1e-30, min_learning_rate=1e-30, max_minutes=None)


def row(work: Path, seed: int) -> list:
    """One seed's row of the table."""
    fit = json.loads((work / f"fit-{seed}.json").read_text())
    starts = fit["starts"]
    trained = json.loads((work / f"sindyc-{seed}" / "summary.json").read_text())
    out = [seed, float(fit["chosen"]), sum(v["fit_seconds"] for v in starts.values())]
    out += [starts[f"{t:g}"].get("validation_error", "refused") for t in THRESHOLDS]
    out += [trained["best_validation_error"], trained["best_epoch"], trained["epochs_run"]]
    return [*out, trained["seconds"]]


def table(work: Path, result: Path, seeds: list[int]) -> None:
    """Write the seeds' rows to ``result``, and copy their evaluations beside it
    (``RESULT-stem/eval-{start,sindyc}-SEED.json``)."""
    header = ["seed", "chosen threshold", "SINDYc fits (s)"]
    header += [f"start, threshold {t:g}: validation error" for t in THRESHOLDS]
    header += ["trained: best validation error", "best epoch", "epochs", "training s"]
    record = {
        "command": "PYTHONPATH=src python benchmarks/sindyc_start.py WORK SEED --max-minutes "
        "12 (one torch thread, the shared 2-core machine: three processes at a time)",
        "header": header,
        "rows": [row(work, s) for s in seeds],
    }
    result.write_text(json.dumps(record, indent=1) + "\n")
    folder = result.with_suffix("")
    folder.mkdir(exist_ok=True)
    for seed in seeds:
        for name in ("start", "sindyc"):
            shutil.copyfile(work / f"eval-{name}-{seed}.json", folder / f"eval-{name}-{seed}.json")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--table", nargs="+", metavar=("WORK RESULT", "SEED"))
    parser.add_argument("work", nargs="?", type=Path)
    parser.add_argument("seed", nargs="?", type=int)
    parser.add_argument("--max-minutes", type=float)
    parser.add_argument("--trajectories", type=int, help="fewer, for a smoke test")
    parser.add_argument("--system", default="c2")
    args = parser.parse_args()
    if args.table:
        work, result, *seeds = args.table
        table(Path(work), Path(result), [int(s) for s in seeds])
    else:
        run_seed(args.work, args.seed, args.max_minutes, args.trajectories, args.system)


if __name__ == "__main__":
    main()
