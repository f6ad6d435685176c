"""Plain-text tables of error statistics, for the terminal and for reports."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from .metrics import ErrorStats

__all__ = ["format_error_table"]


def format_error_table(
    results: Mapping[str, ErrorStats], state_names: Sequence[str], markdown: bool = False
) -> str:
    """Per-state mean |error| (± std) at each horizon, one column block per method.

    With two methods, a ``ratio`` column gives first / second (below 1: the first is better).
    """
    names = list(results)
    stats = [results[k] for k in names]
    horizons = stats[0].horizons
    header = ["horizon (s)", "state"] + [f"{k} mean±std" for k in names]
    if len(names) == 2:
        header.append(f"{names[0]}/{names[1]}")
    rows: list[list[str]] = []
    for h_i, h in enumerate(horizons):
        for s_i, s in enumerate(state_names):
            row = [f"{h:g}", s]
            for st in stats:
                row.append(f"{st.mean_abs_error[h_i, s_i]:.4g} ± {st.std_abs_error[h_i, s_i]:.3g}")
            if len(names) == 2:
                den = stats[1].mean_abs_error[h_i, s_i]
                row.append(f"{stats[0].mean_abs_error[h_i, s_i] / den:.3g}" if den > 0 else "-")
            rows.append(row)
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join(fmt.format(*r) for r in [header, *rows])
