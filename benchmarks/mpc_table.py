"""Print the markdown table of one ``flinn control --mpc --json`` file, in the format of
docs/mpc_notes.md (tests/test_mpc_notes.py checks every cell against the file).

    python benchmarks/mpc_table.py docs/results/mpc/c1_control_recipe.json
"""

from __future__ import annotations

import json
import math
import sys

NAMES = {
    "mpc": "learned MPC",
    "koopman": "Koopman MPC (EDMDc)",
    "linear": "saturated linear law",
    "nmpc": "nonlinear MPC (true model)",
}


def _seconds(value: float | None) -> str:
    return "never" if value is None or math.isinf(value) else f"{value:.3g} s"


def table(result: dict) -> list[str]:
    """The table's lines: header, rule, one row per controller present."""
    limited = list(result["mpc"]["x_violation_max"])
    anchored = "nmpc" in result  # a plant without a known model has no nonlinear MPC
    head = "| controller | cost (mean) |"
    head += " vs nmpc: total / median / max |" if anchored else ""
    head += " max u over limit |"
    for i in limited:
        name = f"x{int(i) + 1}"
        head += f" max {name} over limit (% of width) | {name} limit binds (starts) |"
    head += " settled | median settling | max offset (box) | solve median / p99 (ms) |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for key, label in NAMES.items():
        if key not in result:
            continue
        s, r = result[key], result[key].get("cost_ratio_to_nmpc")
        ratio = f"{r['total']:.3f} / {r['median']:.3f} / {r['max']:.3f}" if r else "1"
        row = f"| {label} | {s['cost_mean']:.2f} |" + (f" {ratio} |" if anchored else "")
        row += f" {s['u_violation_max']:.2g} |"
        for i in limited:
            row += (
                f" {s['x_violation_max'][i]:.3g} ({s['x_violation_pct_max'][i]:.2f} %) |"
                f" {s['x_at_limit_starts'][i]}/20 |"
            )
        cpu = s["solve_cpu_ms_median"]
        extra = f" (QP CPU {cpu:.3g} / {s['solve_cpu_ms_p99']:.3g})" if cpu is not None else ""
        extra += " per loop" if key == "linear" else ""
        row += (
            f" {s['settled']}/20 | {_seconds(s['settling_median_s'])} | {s['offset_max']:.2g} |"
            f" {s['solve_ms_median']:.3g} / {s['solve_ms_p99']:.3g}{extra} |"
        )
        lines.append(row)
    return lines


if __name__ == "__main__":
    with open(sys.argv[1], encoding="utf-8") as handle:
        print("\n".join(table(json.load(handle))))
