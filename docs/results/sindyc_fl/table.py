"""Print the table of docs/sindyc_fl.md from the `flinn control --json` files here.

python docs/results/sindyc_fl/table.py c1.json c3.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
CONTROLLERS = ("learned", "analytic_exact", "analytic_wrong", "sindyc-fl")


def seconds(value: float | None) -> str:
    """A settling time in s, or "never"."""
    return "never" if value is None else f"{value:.3g}"


def number(value: float | None) -> str:
    """An offset or RMS, three significant digits, or "-"."""
    return "-" if value is None else f"{value:.3g}"


def rows(name: str) -> list[str]:
    """One markdown row per scenario and controller of the file ``name``."""
    result = json.loads((HERE / name).read_text(encoding="utf-8"))
    out = []
    for scenario, entry in result["scenarios"].items():
        for key in CONTROLLERS:
            if key not in entry:
                continue
            m = entry[key]
            ratio = entry.get(f"{key}_vs_exact" if key != "learned" else "learned_vs_exact", {})
            cells = [
                result["system"],
                scenario,
                key,
                f"{round(20 * m['settled_fraction'])}/20",
                seconds(m["settling_time_median_s"]),
                seconds(m["settling_time_max_s"]),
                "1" if key == "analytic_exact" else number(ratio.get("settling_time_median")),
                number(m["offset_max"]),
                number(m.get("rms_tracking_median")),
            ]
            out.append("| " + " | ".join(cells) + " |")
    return out


if __name__ == "__main__":
    print(
        "| system | scenario | controller | settled | median settling (s) | max settling (s) "
        "| median vs exact | max offset (box) | RMS tracking |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for arg in sys.argv[1:]:
        print("\n".join(rows(arg)))
