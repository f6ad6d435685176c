"""The reproduction report: report.md, report.html and metrics.json from one metrics dict.

Every number in the report is formatted from ``metrics.json``'s values by :func:`fmt`, so the
two always agree.
"""

from __future__ import annotations

import html
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_write_text
from .summary_table import summary_table

__all__ = [
    "control_rows",
    "control_seeds_table",
    "control_table",
    "fmt",
    "peers_table",
    "render_blocks",
    "results_table",
    "update_results_tables",
    "write_report",
]


def fmt(value: float | None) -> str:
    """How the report prints a number (4 significant digits; None: a time never reached)."""
    if value is None or value == float("inf"):
        return "never"
    return f"{value:.4g}"


def results_table(metrics: dict[str, Any]) -> str:
    """The long-horizon comparison of a metrics.json as one markdown table.

    One row per horizon; per state the learned and the analytic mean |x_hat - x| over the
    test trajectories, formatted by :func:`fmt`.
    """
    block, names = metrics["long_horizon"], metrics["state_names"]
    header = ["t (s)"] + [f"{n} {m}" for n in names for m in ("learned", "analytic")]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for h_i, h in enumerate(metrics["horizons"]):
        cells = [fmt(h)]
        for s_i in range(len(names)):
            cells += [fmt(block[k]["mean_abs_error"][h_i][s_i]) for k in ("learned", "analytic")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


_CONTROLLERS = ("learned", "analytic_exact", "analytic_wrong", "analytic_frictionless")
_CONTROL_HEADER = (
    "scenario",
    "controller",
    "settled",
    "settling median / max (s)",
    "offset max (box)",
    "ISE median",
    "peak abs(u)",
    "RMS tracking",
)


def control_rows(benchmark: dict[str, Any]) -> tuple[tuple[str, ...], list[tuple[str, ...]]]:
    """A closed-loop benchmark (``flinn control --json``) as table rows, with the header.

    One row per scenario and controller: the starts that settled, the median and worst
    settling time, the worst steady-state offset (in box widths), the median ISE, the peak
    ``|u|`` and, for tracking, the median RMS error; then the learned / exact ratios.
    """
    starts = len(benchmark.get("initial_states", []))
    rows: list[tuple[str, ...]] = []
    for name, scenario in benchmark["scenarios"].items():
        for controller in (c for c in _CONTROLLERS if c in scenario):
            m = scenario[controller]
            settled = (
                f"{round(m['settled_fraction'] * starts)}/{starts}"
                if starts
                else fmt(m["settled_fraction"])
            )
            times = f"{fmt(m['settling_time_median_s'])} / {fmt(m['settling_time_max_s'])}"
            rms = fmt(m["rms_tracking_median"]) if "rms_tracking_median" in m else ""
            rows.append(
                (name, controller, settled, times, fmt(m["offset_max"]), fmt(m["ise_median"]))
                + (fmt(m["peak_u_max"]), rms)
            )
        ratios = scenario.get("learned_vs_exact", {})
        if ratios:
            text = ", ".join(f"{k} {fmt(v)}" for k, v in ratios.items())
            rows.append((name, "learned / exact", text, "", "", "", "", ""))
    return _CONTROL_HEADER, rows


def control_table(benchmark: dict[str, Any]) -> str:
    """:func:`control_rows` as one markdown table."""
    header, rows = control_rows(benchmark)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def control_seeds_table(benchmarks: list[dict[str, Any]]) -> str:
    """The learned controller over several benchmarks (one per seed) as mean +- std: per
    scenario the settled share, the settling-time ratios to the exact analytic law, the
    worst offset (box widths) and, for tracking, the RMS ratio; the scenarios every
    benchmark ran, in the first one's order."""
    header = (
        "scenario",
        "seeds",
        "settled",
        "settling median / exact",
        "settling max / exact",
        "offset max (box)",
        "RMS tracking / exact",
    )
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]

    def stat(values: list[float | None]) -> str:
        if any(v is None for v in values):
            return "never (some seed)"
        a = np.asarray(values, dtype=np.float64)
        return f"{fmt(float(a.mean()))} +- {fmt(float(a.std()))}"

    common = [n for n in benchmarks[0]["scenarios"] if all(n in b["scenarios"] for b in benchmarks)]
    for name in common:
        scenarios = [b["scenarios"][name] for b in benchmarks]
        ratios = [s.get("learned_vs_exact", {}) for s in scenarios]
        rms = [r.get("rms_tracking_median") for r in ratios]
        row = (
            name,
            str(len(benchmarks)),
            stat([s["learned"]["settled_fraction"] for s in scenarios]),
            stat([r.get("settling_time_median") for r in ratios]),
            stat([r.get("settling_time_max") for r in ratios]),
            stat([s["learned"]["offset_max"] for s in scenarios]),
            stat(rms) if "rms_tracking_median" in ratios[0] else "",
        )
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _spread(values: np.ndarray) -> str:
    """``mean +- std``, or the mean alone where every value is the same (to rounding)."""
    mean, std = float(values.mean()), float(values.std())
    return fmt(mean) if std <= 1e-9 * abs(mean) else f"{fmt(mean)} +- {fmt(std)}"


def evaluation_seeds_table(evaluations: list[dict[str, Any]]) -> str:
    """Several ``flinn evaluate --json`` files (one per training seed, the same test
    trajectories) as one table: per horizon and state, the learned mean |error| as mean +- std
    over the seeds, the analytic baseline's, and the learned / analytic ratio as mean +- std
    with its worst seed."""
    first = evaluations[0]
    learned = np.asarray([e["learned"]["mean_abs_error"] for e in evaluations], np.float64)
    analytic = np.asarray([e["analytic"]["mean_abs_error"] for e in evaluations], np.float64)
    ratio = learned / analytic
    header = ("t (s)", "state", "learned", "analytic", "learned / analytic", "worst seed")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for h_i, h in enumerate(first["horizons"]):
        for s_i, name in enumerate(first["state_names"]):
            col = (slice(None), h_i, s_i)
            row = (
                fmt(h),
                name,
                _spread(learned[col]),
                _spread(analytic[col]),
                _spread(ratio[col]),
                fmt(float(ratio[col].max())),
            )
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def stored_table(data: dict[str, Any]) -> str:
    """A JSON table ``{"header": [...], "rows": [[...], ...]}`` as markdown (numbers by
    :func:`fmt`)."""
    lines = ["| " + " | ".join(data["header"]) + " |", "|" + "---|" * len(data["header"])]
    for row in data["rows"]:
        cells = [fmt(v) if isinstance(v, float) else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _peers_with_errors(metrics: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The peers that were fit and have errors (not skipped, not every rollout blown up)."""
    return {
        name: block
        for name, block in metrics["peers"]["models"].items()
        if block["skipped"] is None and block["mean_abs_error"] is not None
    }


def _peer_columns(metrics: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Learned, analytic and every peer with errors, by label (``name*``: a peer judged on
    fewer test trajectories than the learned model, the others blew up)."""
    lh, tests = metrics["long_horizon"], metrics["peers"]["test_trajectories"]
    shown = {
        f"{name}*" if block["trajectories"] < tests else name: block
        for name, block in _peers_with_errors(metrics).items()
    }
    return {"learned": lh["learned"], "analytic": lh["analytic"], **shown}


def peers_table(metrics: dict[str, Any]) -> str:
    """A reproduction's peers next to the learned model and the analytic baseline: mean
    |x_hat - x| per horizon and state on the same test trajectories, as one markdown table
    (the report's)."""
    return _markdown([_error_table(metrics, _peer_columns(metrics))]).rstrip("\n")


#: In a markdown file, ``<!-- results: PATH -->`` marks the table rendered from PATH (a
#: reproduction's metrics.json), ``<!-- control: PATH -->`` one rendered from a closed-loop
#: benchmark's JSON, ``<!-- control-seeds: PATH,PATH,... -->`` the mean +- std of several,
#: ``<!-- evaluation-seeds: PATH,PATH,... -->`` that of several ``flinn evaluate`` files, and
#: ``<!-- table: PATH -->`` a stored header-and-rows table, ``<!-- peers: PATH -->`` a
#: reproduction's peers next to its learned model (:func:`peers_table`), and
#: ``<!-- summary: PATH -->`` a summary whose cells look their numbers up in result files
#: (:func:`~flinn.evaluation.summary_table.summary_table`).
_RESULTS_MARK = re.compile(
    r"<!-- (results|control|control-seeds|evaluation-seeds|table|peers|summary): (\S+) -->\n\n"
    r"((?:\|.*\|\n)*)"
)
_SEVERAL = ("control-seeds", "evaluation-seeds")
_RENDERERS = {
    "results": results_table,
    "control": control_table,
    "control-seeds": control_seeds_table,
    "evaluation-seeds": evaluation_seeds_table,
    "table": stored_table,
    "peers": peers_table,
}


def update_results_tables(text: str, root: str | Path) -> str:
    """``text`` (a markdown file) with every marked table re-rendered from its JSON file.

    A table follows its marker ``<!-- results: docs/results/c1-paper/metrics.json -->`` (or
    ``<!-- control: PATH -->``) after one blank line; ``PATH`` is relative to ``root``, and
    ``PATH#a.b`` takes the block ``["a"]["b"]`` of that file (a benchmark inside a
    reproduction's metrics.json: ``metrics.json#control.control``).
    """

    def load(path: str) -> Any:
        file, _, keys = path.partition("#")
        data = json.loads((Path(root) / file).read_text(encoding="utf-8"))
        for key in keys.split(".") if keys else ():
            data = data[key]
        return data

    def render(match: re.Match[str]) -> str:
        kind, path = match.group(1), match.group(2)
        if kind == "summary":
            return f"<!-- {kind}: {path} -->\n\n{summary_table(load(path), root)}\n"
        data = [load(p) for p in path.split(",")] if kind in _SEVERAL else load(path)
        return f"<!-- {kind}: {path} -->\n\n{_RENDERERS[kind](data)}\n"

    return _RESULTS_MARK.sub(render, text)


@dataclass(frozen=True)
class _Block:
    kind: str  # "h1", "h2", "p", "table", "image", "quote"
    text: str = ""
    header: tuple[str, ...] = ()
    rows: tuple[tuple[str, ...], ...] = ()


def _error_table(
    metrics: dict[str, Any],
    columns: dict[str, dict[str, Any]],
    ratio: list[list[float | None]] | None = None,
) -> _Block:
    """Per state and horizon, mean |error| of each method, and the stored first/second ratio."""
    names, horizons = metrics["state_names"], metrics["horizons"]
    labels = list(columns)
    header = ["t (s)", "state", *[f"{k} mean \\|error\\|" for k in labels]]
    show_ratio = ratio is not None
    if show_ratio:
        header.append(f"{labels[0]} / {labels[1]}")
    rows = []
    for h_i, h in enumerate(horizons):
        for s_i, name in enumerate(names):
            vals = [columns[k]["mean_abs_error"][h_i][s_i] for k in labels]
            row = [fmt(h), name, *[fmt(v) for v in vals]]
            if show_ratio:
                value = ratio[h_i][s_i]
                row.append("-" if value is None else fmt(value))
            rows.append(tuple(row))
    return _Block("table", header=tuple(header), rows=tuple(rows))


def _comparison_table(
    metrics: dict[str, Any],
    block: dict[str, Any],
    first: str,
    second: str,
    labels: tuple[str, str] | None = None,
) -> _Block:
    """The table of one stored comparison ``{first, second, ratio_<first>_to_<second>}``."""
    a, b = labels or (first, second)
    return _error_table(
        metrics, {a: block[first], b: block[second]}, block[f"ratio_{first}_to_{second}"]
    )


def _eigen_text(eigs: Sequence[Sequence[float]]) -> str:
    return ", ".join(
        fmt(re) if abs(im) < 1e-12 else f"{fmt(re)}{'+' if im >= 0 else '-'}{fmt(abs(im))}j"
        for re, im in eigs
    )


def _section(title: str, *paragraphs: str) -> list[_Block]:
    """A section's heading and its opening paragraphs."""
    return [_Block("h2", title), *(_Block("p", text) for text in paragraphs)]


def _figure(figures: dict[str, str], key: str) -> list[_Block]:
    """The figure ``key`` as an image block, or none where the reproduction made no such
    figure."""
    return [_Block("image", figures[key])] if figures.get(key) else []


def render_blocks(metrics: dict[str, Any]) -> list[_Block]:
    """The report's content, in order, built only from ``metrics``: one section builder per
    kind of block, each skipped where ``metrics`` lacks its study."""
    figures = metrics.get("figures", {})
    b = _title_blocks(metrics)
    b += _configuration_blocks(metrics, figures)
    b += _long_horizon_blocks(metrics, figures)
    b += _single_step_blocks(metrics, figures)
    if "noise" in metrics:
        b += _noise_blocks(metrics, figures)
    if "l4" in metrics:
        b += _l4_blocks(metrics, figures)
    if "two_stage" in metrics:
        b += _two_stage_blocks(metrics)
    if "closed_loop" in metrics:
        b += _closed_loop_blocks(metrics["closed_loop"], figures)
    if "control" in metrics:
        b += _control_blocks(metrics["control"], figures)
    if "peers" in metrics:
        b += _peer_blocks(metrics)
    return b


def _title_blocks(metrics: dict[str, Any]) -> list[_Block]:
    system = metrics["system"].upper()
    return [
        _Block("h1", f"flinn reproduction: {system} ({metrics['budget']} budget)"),
        _Block("quote", metrics["budget_description"]),
    ]


def _data_rows(data: dict[str, Any]) -> list[tuple[str, str]]:
    """The training and test sets, one row each."""
    rows = []
    if data.get("train"):
        d = data["train"]
        rows.append(
            (
                "training data",
                f"{d['trajectories']} trajectories x {fmt(d['duration_s'])}"
                f" s at {fmt(d['rate_hz'])} Hz ({d['samples']} samples, seed {d['seed']})",
            )
        )
    d = data["test"]
    rows.append(
        (
            "test data",
            f"{d['trajectories']} fresh trajectories x {fmt(d['duration_s'])} s"
            f" at {fmt(d['rate_hz'])} Hz (seed {d['seed']})",
        )
    )
    return rows


def _training_rows(tr: dict[str, Any]) -> list[tuple[str, str]]:
    """How the main model was trained (or where it was reused from)."""
    rows = []
    if "seconds" in tr:
        rows += [
            ("training time", f"{fmt(tr['seconds'])} s, {tr['epochs']} epochs ({tr['stopped']})"),
            (
                "validation error",
                f"{fmt(tr['initial_validation_error'])} at start -> "
                f"{fmt(tr['best_validation_error'])} best (mean \\|x_hat - x\\| / std_x)",
            ),
            ("final losses", ", ".join(f"{k} {fmt(v)}" for k, v in tr["final_losses"].items())),
            ("run folder", tr["run"]),
        ]
    if "reused_run" in tr:
        rows.append(("model", f"reused from {tr['reused_run']}"))
    return rows


def _configuration_blocks(metrics: dict[str, Any], figures: dict[str, str]) -> list[_Block]:
    tr = metrics["training"]
    rows = _data_rows(metrics["data"]) + _training_rows(tr)
    rows += [
        ("learned eigenvalues of A", _eigen_text(tr["eigenvalues_A"])),
        (
            "machine",
            f"{metrics['device']}, {metrics['threads']} torch thread(s), flinn "
            f"{metrics['flinn_version']}",
        ),
        ("wall time of the reproduction", f"{fmt(metrics['wall_time_s'])} s"),
    ]
    table = _Block("table", header=("item", "value"), rows=tuple(rows))
    return [*_section("Configuration"), table, *_figure(figures, "training_data")]


def _long_horizon_blocks(metrics: dict[str, Any], figures: dict[str, str]) -> list[_Block]:
    lh = metrics["long_horizon"]
    b = _section(
        "Long-horizon error (learned vs analytic with the uncertain model)",
        "Open-loop prediction from each test trajectory's initial state, v from "
        "the measured states (Algorithm 1); the analytic feedback linearization uses "
        "the paper's slightly wrong model, integrated together with the true system ("
        + lh.get("analytic_integrator", "adaptive")
        + "). Below 1 in the "
        "last column: the learned model is better.",
    )
    if lh.get("analytic_unconverged_samples"):
        b.append(
            _Block(
                "p",
                f"Mapping the analytic chain back to x did not converge at "
                f"{lh['analytic_unconverged_samples']} samples (Newton's last iterate "
                "is used there): the wrong model's z left phi's range.",
            )
        )
    b += _figure(figures, "long_horizon")
    b.append(_comparison_table(metrics, lh, "learned", "analytic"))
    return b


def _single_step_blocks(metrics: dict[str, Any], figures: dict[str, str]) -> list[_Block]:
    ss = metrics["single_step"]
    b = _section(
        "Single-step error",
        "One sampling period ahead, mean \\|x_hat(T) - x(T)\\| per state: from "
        "every sample of the test trajectories, and from random states and inputs "
        "of the whole initial box (which holds states the data never visits).",
    )
    b += _figure(figures, "single_step")
    rows = tuple(
        (label, str(ss[key]["samples"]), *[fmt(v) for v in ss[key]["mean_abs_error"]])
        for key, label in (
            ("test_trajectories", "test trajectories"),
            ("initial_box", "initial box"),
        )
    )
    b.append(_Block("table", header=("points", "samples", *metrics["state_names"]), rows=rows))
    return b


def _noise_blocks(metrics: dict[str, Any], figures: dict[str, str]) -> list[_Block]:
    nz = metrics["noise"]
    b = _section(
        f"Noise study (variance {fmt(nz['variance'])})",
        "Gaussian noise in training and test data; errors against the true "
        "state; the analytic solution knows the exact model apart from the noise.",
    )
    for kind in ("measurement", "process"):
        if kind in nz:
            b.append(_Block("p", f"**{kind.capitalize()} noise**"))
            b += _figure(figures, f"noise_{kind}")
            b.append(_comparison_table(metrics, nz[kind], "learned", "analytic"))
    return b


def _l4_blocks(metrics: dict[str, Any], figures: dict[str, str]) -> list[_Block]:
    l4 = metrics["l4"]
    b = _section(
        f"L4 study (a4 = {fmt(l4['a4'])})",
        "Same data, seed and budget, with and without L4 = \\|\\|det A\\| - 1\\|. "
        "The paper saw poles 0.9951 and 0.75 without, 0.9954 and 0.9881 with.",
    )
    b.append(
        _Block(
            "table",
            header=("training", "eigenvalues of A"),
            rows=(
                ("without L4", _eigen_text(l4["eigenvalues_A_without"])),
                ("with L4", _eigen_text(l4["eigenvalues_A_with"])),
            ),
        )
    )
    b += _figure(figures, "l4")
    b.append(_comparison_table(metrics, l4, "with", "without", ("with L4", "without L4")))
    return b


def _two_stage_blocks(metrics: dict[str, Any]) -> list[_Block]:
    ts = metrics["two_stage"]
    return [
        *_section(
            "Two-stage training (Remark 3) vs joint training",
            f"Stage 1 learns gamma = -alpha/beta (with phi, A, B) on "
            f"{ts['zero_input_trajectories']} zero-input trajectories; stage 2 holds "
            "gamma and learns beta on the multi-sine data. Same budget as joint.",
        ),
        _comparison_table(metrics, ts, "two_stage", "joint", ("two-stage", "joint")),
    ]


def _discrete_poles(cl: dict[str, Any]) -> str:
    """`` (z = exp(s T) = ...)``: the discrete poles the gain was placed with, where stored."""
    poles = cl.get("poles_discrete")
    if not poles:
        return ""
    return " (z = exp(s T) = " + ", ".join(f"{float(p):.6g}" for p in poles) + ")"


def _closed_loop_blocks(cl: dict[str, Any], figures: dict[str, str]) -> list[_Block]:
    """The paper's section V regulation: settling time of each start, v = 0 and with K."""
    b = _section(
        "Closed loop through the learned linearization (section V)",
        "u = alpha(x) + beta(x) (v_eq + K (phi(x) - phi(x_eq))), the paper's law "
        "with the least-squares equilibrium feed-forward v_eq, no integrator, saturated "
        "to the training input range, on the true system "
        f"(sampled at T, zero-order hold), x_eq = {cl['x_eq']}, K placing the "
        "learned (A, B)'s poles at s = "
        + ", ".join(fmt(p) for p in cl["poles_continuous"])
        + " /s"
        + _discrete_poles(cl)
        + "; convergence time: first time after which the state stays "
        f"within {fmt(cl['radius'])} (max norm) of x_eq.",
    )
    b += _figure(figures, "closed_loop")

    def settle(t: float | None, diverged: bool) -> str:
        return "diverged" if diverged else fmt(t)

    runs = zip(
        cl["initial_states"],
        cl["convergence_time_v0_s"],
        cl["convergence_time_K_s"],
        cl["diverged_v0"],
        cl["diverged_K"],
        strict=True,
    )
    rows = tuple(
        (str(i + 1), ", ".join(fmt(v) for v in x0), settle(t0, d0), settle(t1, d1))
        for i, (x0, t0, t1, d0, d1) in enumerate(runs)
    )
    header = ("run", "x(0)", "v = 0: settled at (s)", "with K: settled at (s)")
    b.append(_Block("table", header=header, rows=rows))
    return b


def _peer_blocks(metrics: dict[str, Any]) -> list[_Block]:
    """The peers section: how they were fit, their errors next to learned and analytic, and
    where a peer beats the learned model (computed from the tables, cell by cell)."""
    peers, lh = metrics["peers"], metrics["long_horizon"]
    names, horizons = metrics["state_names"], metrics["horizons"]
    models = peers["models"]
    tests = peers["test_trajectories"]
    b = _section(
        "Peers on the same test trajectories",
        f"Established identification methods, each fit on the main model's "
        f"{peers['training_trajectories']} training trajectories with its hyper-parameters "
        f"chosen on a validation split of them ({fmt(100 * peers['validation_fraction'])} "
        "% of the trajectories, never the test set), then refit on all of them; open-loop "
        "rollouts from each test trajectory's first state with the logged inputs held "
        "over each sampling period (sindyc-fl: the analytic feedback linearization of the "
        "identified SINDYc model, run like the analytic baseline). A rollout that leaves "
        f"{fmt(peers['guard_factor'])} times the training data's largest \\|x_i\\| is "
        "counted as blown up and left out of that peer's errors (a * marks a peer judged "
        "on fewer trajectories than the learned model). Fit: the final fit on the whole "
        "training data; search: the choice on the split (sindyc-fl reuses sindyc's).",
    )
    rows = []
    for name, block in models.items():
        if block["skipped"] is not None:
            rows.append((name, "skipped", "", "", block["skipped"]))
            continue
        blown = round(block["blown_up_fraction"] * tests)
        chosen = ", ".join(f"{k}={v}" for k, v in block["hyperparameters"].items()) or "-"
        rows.append(
            (
                name,
                f"{blown}/{tests}",
                fmt(block["fit_seconds"]),
                fmt(block["selection_seconds"]),
                chosen,
            )
        )
    header = ("peer", "blown up", "fit (s)", "search (s)", "chosen on validation")
    b.append(_Block("table", header=header, rows=tuple(rows)))
    b.append(_error_table(metrics, _peer_columns(metrics)))
    b += _figure(metrics.get("figures", {}), "peers")
    wins = []
    for name, block in _peers_with_errors(metrics).items():
        cells = [
            f"{state} at {fmt(h)} s"
            for h_i, h in enumerate(horizons)
            for s_i, state in enumerate(names)
            if block["mean_abs_error"][h_i][s_i] < lh["learned"]["mean_abs_error"][h_i][s_i]
        ]
        if cells:
            where = (
                "at every horizon and state"
                if len(cells) == len(horizons) * len(names)
                else f"on {', '.join(cells)}"
            )
            subset = block["trajectories"]
            note = f" (over its {subset} of {tests} trajectories that did not blow up)"
            wins.append(f"{name} {where}" + (note if subset < tests else ""))
    text = (
        "Where a peer beats the learned model (lower mean \\|error\\|): " + "; ".join(wins) + "."
        if wins
        else "No peer beats the learned model at any horizon and state."
    )
    b.append(_Block("p", text))
    lost = [name for name, block in models.items() if block.get("trajectories") == 0]
    if lost:
        b.append(_Block("p", f"Every test rollout blew up for {', '.join(lost)}."))
    return b


def _control_blocks(control: dict[str, Any], figures: dict[str, str]) -> list[_Block]:
    """The closed-loop benchmark section: the paper-loss model, then the control model."""
    training = control["control"]["training"]
    outputs = control.get("outputs", ["x1"])  # reports before outputs were recorded: x1
    b = _section(
        "Closed-loop benchmark: learned against analytic feedback linearization",
        f"Servo law through each model (feed-forward, integral action on "
        f"{', '.join(outputs)} for the learned one, saturation to the training input "
        "range), on the true system with a "
        "zero-order hold; starts drawn from half the training box; settled: inside 1 % "
        "of the box width per state, and staying there; ratios are learned / exact "
        "analytic. First the main model (the paper's loss), then a model trained for "
        f"control: the one-step term with a5 = {fmt(training['a5'])}, then one "
        f"identification round (its own controller with dither at {outputs[0]} = "
        + ", ".join(fmt(t) for t in training["round_targets_x1"])
        + f"; {training['round_runs']} runs of {fmt(training['round_duration_s'])} s"
        + _round_starts(training)
        + "), "
        "judged on its last checkpoint.",
    )
    for key, title in (("paper_loss", "The paper's loss"), ("control", "Trained for control")):
        header, rows = control_rows(control[key])
        b.append(_Block("p", f"**{title}**"))
        b.append(_Block("table", header=header, rows=tuple(rows)))
        b += _figure(figures, "control_paper_loss" if key == "paper_loss" else "control_trained")
    return b


def _round_starts(training: dict[str, Any]) -> str:
    """Where the round's loops started (reports before it was recorded: nothing)."""
    fraction = training.get("round_start_fraction")
    return "" if fraction is None else f" from within {fmt(fraction)} of the box"


def _markdown(blocks: list[_Block]) -> str:
    out: list[str] = []
    for blk in blocks:
        if blk.kind == "h1":
            out.append(f"# {blk.text}")
        elif blk.kind == "h2":
            out.append(f"## {blk.text}")
        elif blk.kind == "quote":
            out.append(f"> {blk.text}")
        elif blk.kind == "p":
            out.append(blk.text)
        elif blk.kind == "image":
            out.append(f"![{Path(blk.text).stem}]({blk.text})")
        elif blk.kind == "table":
            lines = ["| " + " | ".join(blk.header) + " |", "|" + "---|" * len(blk.header)]
            lines += ["| " + " | ".join(r) + " |" for r in blk.rows]
            out.append("\n".join(lines))
    return "\n\n".join(out) + "\n"


def _inline(text: str) -> str:
    text = html.escape(text.replace("\\|", "|"))
    while text.count("**") >= 2:
        text = text.replace("**", "<b>", 1).replace("**", "</b>", 1)
    return text


def _html(blocks: list[_Block], title: str) -> str:
    out = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
        "</title><style>body{font-family:sans-serif;max-width:60em;margin:2em auto;}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
        "padding:2px 8px;text-align:right}img{max-width:100%}blockquote{background:#fff3cd;"
        "padding:0.5em 1em}</style></head><body>"
    ]
    for blk in blocks:
        if blk.kind in ("h1", "h2"):
            out.append(f"<{blk.kind}>{_inline(blk.text)}</{blk.kind}>")
        elif blk.kind == "quote":
            out.append(f"<blockquote>{_inline(blk.text)}</blockquote>")
        elif blk.kind == "p":
            out.append(f"<p>{_inline(blk.text)}</p>")
        elif blk.kind == "image":
            out.append(f"<p><img src='{html.escape(blk.text)}' alt=''></p>")
        elif blk.kind == "table":
            head = "".join(f"<th>{_inline(h)}</th>" for h in blk.header)
            body = "".join(
                "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in blk.rows
            )
            out.append(f"<table><tr>{head}</tr>{body}</table>")
    out.append("</body></html>")
    return "\n".join(out)


def write_report(folder: str | Path, metrics: dict[str, Any]) -> list[Path]:
    """Write ``metrics.json``, ``report.md`` and ``report.html`` into ``folder``."""
    folder = Path(folder)
    blocks = render_blocks(metrics)
    paths = [folder / "metrics.json", folder / "report.md", folder / "report.html"]
    atomic_write_text(paths[0], json.dumps(metrics, indent=2) + "\n")
    atomic_write_text(paths[1], _markdown(blocks))
    atomic_write_text(paths[2], _html(blocks, blocks[0].text))
    return paths
