"""Write the table of docs/prior.md's "An L-BFGS polish" from the files here.

Each ``<system>-seed<K>.json`` is the ``polish.json`` that ``benchmarks/lbfgs_polish.py
RUN OUT 10 4096`` wrote for the no-prior default run of that system and seed (the runs of
docs/results/prior/ramp/default-<system>-seed<K>.json): 10 rounds of 5 L-BFGS iterations
on 4,096 fixed training windows, the run's own loss, scored on the run's validation split
after each round. ``<system>-seed<K>-lr<LR>.json``: the same with the step ``LR`` (the
fifth argument) instead of torch's 1. Run from the repository root:
``python docs/results/prior/polish/summarize.py``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

HERE = Path(__file__).resolve().parent
HEADER = [
    "system",
    "seed",
    "L-BFGS step",
    "validation error at the start",
    "best after a round",
    "after the last round",
    "training loss change",
    "kept",
    "seconds",
]


def _plain(value: float) -> float:
    return float(f"{value:.4g}")


def table(root: Path = HERE) -> dict:
    """One row per polished run: validation at the start, the best and the last round's,
    the fixed batch's loss change over the polish, and which model the selection kept."""
    rows = []
    for path in sorted(root.glob("c*-seed*.json")):
        log = json.loads(path.read_text())
        system, seed = re.fullmatch(r"(c\d)-seed(\d)(-lr.*)?", path.stem).groups()[:2]
        rounds = log["log"]
        after = [r["validation_error"] for r in rounds[1:]]
        kept = "the start" if log["best_round"] == 0 else f"round {log['best_round']}"
        rows.append(
            [
                system.upper(),
                int(seed),
                log.get("lr", 1.0),
                _plain(rounds[0]["validation_error"]),
                _plain(min(after)),
                _plain(after[-1]),
                float(f"{rounds[-1]['loss'] - rounds[0]['loss']:.3g}"),
                kept,
                round(log["seconds"]),
            ]
        )
    return {"header": HEADER, "rows": rows}


if __name__ == "__main__":
    (HERE / "summary.json").write_text(json.dumps(table(), indent=1) + "\n")
