"""Train and measure one candidate default model (docs/default_model.md, issue 21 item 1).

For one system, one weight ``a5`` of the one-step loss term and one seed, as a user would:

1. ``flinn train --system NAME --seed SEED --config a5.toml --no-control-model`` (the
   system's recipe with ``[loss] a5 = A5`` laid over it; no identification round);
2. ``flinn simulate --system NAME --trajectories 50 --seed 1000`` (the fresh test set of
   docs/results/defaults) and ``flinn evaluate`` on it (open loop, against the analytic
   baseline from the paper's uncertain model);
3. ``flinn control`` on the true system: 20 seeded starts from half the box, 5 s, default
   poles, inputs saturated to the training range, regulation to the origin and to ``x_eq``
   (C1: (1, 0.26), the issue's; C3: the default, x1 = 0.2); no tracking scenario (the
   targets do not name it; the first two files, C1 and C3 at a5 = 1, seed 0, have it).

It writes ``<out>/NAME-a5-A5-seedSEED.json``: ``{"system", "a5", "seed", "training",
"open_loop" (flinn evaluate --json), "closed_loop" (flinn control --json)}``.

Run: ``python docs/results/default_model/measure.py c1 1.0 0 runs/default-model`` (system,
a5, seed, work folder), one torch thread. ``a5`` = ``default`` measures ``flinn train``'s own
default instead: no ``--config``, so the run holds the predictor and its control model
(``control/``: a fine-tune with the one-step term and one identification round), and
``flinn control`` runs on the control model, ``flinn evaluate`` on the predictor. It writes
``NAME-default-seedSEED.json``. A fifth argument, a run folder of ``a5 = 0`` (the same
command, so the same predictor), saves its training: the script copies it and adds the
control model with ``flinn train --resume COPY --plant system:NAME``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

#: The non-zero equilibrium per system, where the issue names one (C1: x1 = 1).
X_EQ = {"c1": ["1.0", "0.26"]}


def flinn(*args: str) -> None:
    """Run one ``flinn`` command with one torch thread; raise if it fails."""
    cmd = [sys.executable, "-m", "flinn", *args, "--threads", "1"]
    print("+ flinn", " ".join(args), flush=True)
    subprocess.run(cmd, check=True)


def main(
    name: str, a5: float | None, seed: int, work: Path, predictor: Path | None = None
) -> Path:
    """Train, evaluate and benchmark one candidate (``a5`` None: ``flinn train``'s default,
    predictor and control model; ``predictor``: a copy of this run folder, trained by the
    same command, gets its control model by ``flinn train --resume COPY --plant``); return
    the JSON's path."""
    tag = f"{name}-default-seed{seed}" if a5 is None else f"{name}-a5-{a5:g}-seed{seed}"
    run = work / tag
    work.mkdir(parents=True, exist_ok=True)
    config: list[str] = []
    if a5 is not None:
        overlay = work / f"a5-{a5:g}.toml"
        overlay.write_text(f"[loss]\na5 = {a5!r}\n", encoding="utf-8")
        config = ["--config", str(overlay), "--no-control-model"]  # the model alone
    start = time.perf_counter()
    if predictor is None:
        flinn("train", "--system", name, "--seed", str(seed), *config, "--out", str(run))
    else:  # the same predictor, trained before: its control model only
        shutil.copytree(predictor, run, ignore=shutil.ignore_patterns("control", "*_loop.json"))
        flinn("train", "--resume", str(run), "--plant", f"system:{name}")
    wall = time.perf_counter() - start
    test = work / f"{name}-test-seed1000.npz"
    if not test.exists():
        flinn(
            "simulate",
            "--system",
            name,
            "--trajectories",
            "50",
            "--seed",
            "1000",
            "--out",
            str(test),
        )
    flinn(
        "evaluate",
        "--model",
        str(run),
        "--data",
        str(test),
        "--json",
        str(run / "open_loop.json"),
        "--force",
    )
    x_eq = ["--x-eq", *X_EQ[name]] if name in X_EQ else []
    flinn(
        "control",
        "--model",
        str(run),
        "--system",
        name,
        *x_eq,
        "--no-tracking",
        "--json",
        str(run / "closed_loop.json"),
        "--force",
    )
    record = {
        "system": name,
        "a5": "default" if a5 is None else a5,
        "seed": seed,
        "training": {"wall_s": round(wall, 1), **_training(run)},
        "open_loop": json.loads((run / "open_loop.json").read_text(encoding="utf-8")),
        "closed_loop": json.loads((run / "closed_loop.json").read_text(encoding="utf-8")),
    }
    path = work / f"{tag}.json"
    path.write_text(json.dumps(record, indent=1), encoding="utf-8")
    print(f"wrote {path}")
    return path


def _training(run: Path) -> dict:
    """What the run folder says about its training (epochs, best epoch and error), and its
    control model's record where it has one."""
    metrics = run / "summary.json"
    if not metrics.exists():
        return {}
    data = json.loads(metrics.read_text(encoding="utf-8"))
    keep = ("epochs_run", "stopped", "seconds", "best_epoch", "best_validation_error")
    out = {k: data[k] for k in keep if k in data}
    control = run / "control" / "control.json"
    if control.exists():
        out["control_model"] = json.loads(control.read_text(encoding="utf-8"))
    return out


if __name__ == "__main__":
    chosen = None if sys.argv[2] == "default" else float(sys.argv[2])
    given = Path(sys.argv[5]) if len(sys.argv) > 5 else None
    main(sys.argv[1], chosen, int(sys.argv[3]), Path(sys.argv[4]), given)
