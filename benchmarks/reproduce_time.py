"""Time ``flinn reproduce c1 --budget quick`` (``make reproduce``): wall, CPU, load, each step.

Run from the repository root: ``python benchmarks/reproduce_time.py OUT RESULT [--jobs J]
[--before TASKCPU]``. It runs ``flinn reproduce c1 --budget quick --out OUT`` under
``/usr/bin/time -v`` (its CPU: user + system seconds of the whole process tree), samples
``/proc/loadavg`` every 15 s while it runs, and writes RESULT (JSON): the command, the commit,
the load, the total wall and CPU, and each step's wall and CPU seconds from the report's
``metrics.json`` (``steps``). ``--before`` adds the per-step CPU of an earlier measurement
(a JSON of ``{step: [cpu s, wall s]}``, with its own ``--before-note``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any


def _load() -> float:
    """The 1-minute load average."""
    return float(Path("/proc/loadavg").read_text().split()[0])


def _time_field(text: str, label: str) -> float:
    """A number of ``/usr/bin/time -v``'s report, by its label."""
    match = re.search(rf"{re.escape(label)}: ([0-9.:]+)", text)
    if match is None:
        raise SystemExit(f"no '{label}' in /usr/bin/time's output")
    value = match.group(1)
    if ":" in value:  # h:mm:ss or m:ss
        seconds = 0.0
        for part in value.split(":"):
            seconds = 60 * seconds + float(part)
        return seconds
    return float(value)


def run(out: Path, jobs: int | None) -> dict[str, Any]:
    """Run the reproduction once; its timings and the load while it ran."""
    command = ["flinn", "reproduce", "c1", "--budget", "quick", "--out", str(out)]
    if jobs is not None:
        command += ["--jobs", str(jobs)]
    samples: list[float] = []
    done = threading.Event()

    def sample() -> None:
        while not done.wait(15.0):
            samples.append(_load())

    start_load = _load()
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    binary = Path(sys.executable).with_name("flinn")
    timed = ["/usr/bin/time", "-v", str(binary), *command[1:]]
    proc = subprocess.run(timed, capture_output=True, text=True, env=env, check=False)
    done.set()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed:\n{proc.stderr[-3000:]}")
    metrics = json.loads((out / "metrics.json").read_text())
    user, system = (
        _time_field(proc.stderr, "User time (seconds)"),
        _time_field(proc.stderr, "System time (seconds)"),
    )
    return {
        "command": " ".join(command),
        "load_1min_at_start": start_load,
        "load_1min_mean": sum(samples) / len(samples) if samples else start_load,
        "load_samples": len(samples),
        "wall_s": _time_field(proc.stderr, "Elapsed (wall clock) time (h:mm:ss or m:ss)"),
        "report_wall_time_s": metrics["wall_time_s"],
        "user_s": user,
        "system_s": system,
        "cpu_s": user + system,
        "jobs": metrics["jobs"],
        "steps": [
            [name, round(step["seconds"], 1), round(step["cpu_seconds"], 1)]
            for name, step in metrics["steps"].items()
        ],
    }


def _table(result: dict[str, Any]) -> dict[str, Any]:
    """Each step's seconds, for docs/studies.md: before (CPU), after (wall and CPU)."""
    before = dict(result.get("before", {}).get("steps", []))
    header = ["step", "before: CPU s", "after: wall s", "after: CPU s"]
    rows = [
        [name, before.get(name, "-"), wall, cpu] for name, wall, cpu in result["after"]["steps"]
    ]
    return {"header": header, "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="the report folder (new)")
    parser.add_argument("result", type=Path, help="the JSON to write")
    parser.add_argument("--jobs", type=int, default=None)
    parser.add_argument("--before", type=Path, default=None)
    parser.add_argument("--before-note", default="")
    args = parser.parse_args()
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    result: dict[str, Any] = {
        "commit": commit,
        "machine": f"{os.cpu_count()} cores, shared with other sessions; one torch thread "
        "per process, nice 0",
        "started_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "after": run(args.out, args.jobs),
    }
    if args.before is not None:
        rows = json.loads(args.before.read_text())
        result["before"] = {
            "note": args.before_note,
            "cpu_s": round(sum(cpu for cpu, _ in rows.values()), 1),
            "steps": [[name, round(cpu, 1)] for name, (cpu, _) in rows.items()],
        }
    result["table"] = _table(result)
    args.result.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["after"], indent=1))


if __name__ == "__main__":
    main()
