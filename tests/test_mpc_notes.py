"""docs/mpc_notes.md quotes its comparisons (C1, C3, the arm) from the committed result files:
every quoted cost, ratio, violation, settled count, offset and solve time is that file's value
at the quoted precision, and each file records the command that made it."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
NOTES = (DOCS / "mpc_notes.md").read_text(encoding="utf-8")
LABELS = {
    "learned MPC": "mpc",
    "saturated linear law": "linear",
    "nonlinear MPC (true model)": "nmpc",
    "nonlinear MPC": "nmpc",
}


def _table_with_header(link: str) -> tuple[list[str], list[list[str]]]:
    """The header and the rows of the first table after the link to ``link``."""
    start = NOTES.index(f"(results/mpc/{link})")
    rows = []
    for line in NOTES[start:].splitlines()[1:]:
        if line.startswith("|"):
            rows.append([cell.strip() for cell in line.strip("|").split("|")])
        elif rows:
            break
    return rows[0], rows[2:]


def _table_after(link: str) -> list[list[str]]:
    """The rows of the first table after the link to ``link``."""
    return _table_with_header(link)[1]


def _close(quoted: str, value: float) -> bool:
    """``quoted`` is ``value`` written to the digits it shows."""
    quoted = quoted.strip()
    mantissa, _, exponent = quoted.lower().partition("e")
    digits = len(mantissa.split(".")[1]) if "." in mantissa else 0
    scale = 10.0 ** int(exponent) if exponent else 1.0
    return abs(float(quoted) - value) <= 0.5 * 10.0**-digits * scale + 1e-12


def _result(stem: str) -> dict:
    """The committed result file ``docs/results/mpc/<stem>.json``."""
    return json.loads((DOCS / "results" / "mpc" / f"{stem}.json").read_text(encoding="utf-8"))


def _exact_law_ratio() -> float:
    """The tangent MPC on the arm's exact linearization over the nonlinear MPC, total cost."""
    exact = _result("arm_exact_maps_dq1_limit_2p5")
    tangent = exact["exact_hold_v_tangent"]["mpc"]["cost_mean"]
    return tangent / exact["exact_hold_v_frozen"]["nmpc"]["cost_mean"]


@pytest.mark.parametrize("name", ["c1_paper_loss.json"])
def test_quoted_costs_and_settling_are_the_files(name: str) -> None:
    result = json.loads((DOCS / "results" / "mpc" / name).read_text(encoding="utf-8"))
    rows = _table_after(name)
    assert {LABELS[row[0]] for row in rows} == {"mpc", "linear", "nmpc"}
    for row in rows:
        entry = result[LABELS[row[0]]]
        assert _close(row[1], entry["cost_mean"]), row
        if "cost_ratio_to_nmpc" in entry:
            ratios = [float(r) for r in row[2].split("/")]
            stored = entry["cost_ratio_to_nmpc"]
            assert all(
                _close(q, stored[k])
                for q, k in zip(row[2].split("/"), ("total", "median", "max"), strict=True)
            ), (row, stored)
            assert len(ratios) == 3
        assert row[3] == f"{entry['settled']}/20", row
        assert entry["u_violation_max"] == 0.0


def test_the_state_limit_paragraph_is_the_file() -> None:
    result = json.loads(
        (DOCS / "results" / "mpc" / "c1_control_recipe_x2_limit_5.json").read_text("utf-8")
    )
    quoted = re.search(r"leaves it by (\d+\.\d+) \((\d+\.\d+) % of the limit's width\)", NOTES)
    assert quoted is not None
    linear = result["linear"]["x_violation_max"]["1"]
    assert _close(quoted.group(1), linear)
    assert _close(quoted.group(2), 100 * linear / 10.0)  # |x2| <= 5: a width of 10
    assert result["mpc"]["x_violation_max"]["1"] == result["nmpc"]["x_violation_max"]["1"] == 0


LABELS["Koopman MPC (EDMDc)"] = "koopman"
#: The comparisons tabled in the full format (every controller, every figure).
FULL = [
    "c1_control_recipe.json",
    "c3_control_recipe_x4_limit_2.json",
    "c3_control_recipe_x4_limit_10.json",
    "c3_control_recipe_x4_limit_10_hold_v.json",
    "arm_control_recipe_dq1_limit_1p5.json",
    "arm_control_recipe_dq1_limit_2p5.json",
    "arm_default_dq1_limit_2p5.json",
    "arm_default_dq1_limit_1p5.json",
    "arm_default_dq1_limit_2p5_hold_u.json",
    "c1_control_recipe_tangent.json",
    "c3_control_recipe_x4_limit_10_tangent.json",
    "arm_default_dq1_limit_2p5_tangent.json",
    "arm_default_dq1_limit_1p5_tangent.json",
    "reacher_q1dot_limit_3.json",
]


@pytest.mark.parametrize("name", FULL)
def test_full_tables_are_the_files(name: str) -> None:
    result = json.loads((DOCS / "results" / "mpc" / name).read_text(encoding="utf-8"))
    assert result["command"].startswith("flinn control ") and "--mpc" in result["command"]
    header, rows = _table_with_header(name)
    column = {title: i for i, title in enumerate(header)}
    assert {LABELS[row[0]] for row in rows} == {k for k in LABELS.values() if k in result}
    for row in rows:
        entry = result[LABELS[row[0]]]
        assert _close(row[column["cost (mean)"]], entry["cost_mean"]), row
        if "vs nmpc: total / median / max" not in column:  # a plant without a known model
            assert "nmpc" not in result and "cost_ratio_to_nmpc" not in entry
            ratios = None
        else:
            ratios = row[column["vs nmpc: total / median / max"]].split("/")
        if ratios is None:
            pass
        elif "cost_ratio_to_nmpc" in entry:
            stored = entry["cost_ratio_to_nmpc"]
            assert all(
                _close(q, stored[k])
                for q, k in zip(ratios, ("total", "median", "max"), strict=True)
            ), (row, stored)
        else:
            assert ratios == ["1"]
        assert _close(row[column["max u over limit"]], entry["u_violation_max"]), row
        for state, value in entry["x_violation_max"].items():
            title = f"max x{int(state) + 1} over limit (% of width)"
            quoted, pct = re.fullmatch(r"(\S+) \((\S+) %\)", row[column[title]]).groups()
            assert _close(quoted, value) and _close(pct, entry["x_violation_pct_max"][state]), row
            binds = row[column[f"x{int(state) + 1} limit binds (starts)"]]
            assert binds == f"{entry['x_at_limit_starts'][state]}/20", row
        assert row[column["settled"]] == f"{entry['settled']}/20", row
        assert _close(row[column["max offset (box)"]], entry["offset_max"]), row
        solve = re.match(r"(\S+) / (\S+)", row[column["solve median / p99 (ms)"]]).groups()
        assert _close(solve[0], entry["solve_ms_median"]), row
        assert _close(solve[1], entry["solve_ms_p99"]), row


def test_the_koopman_sentence_on_c1_is_the_file() -> None:
    result = json.loads((DOCS / "results" / "mpc" / "c1_control_recipe.json").read_text("utf-8"))
    mpc, koopman = result["mpc"], result["koopman"]
    quoted = re.search(
        r"(\S+)x against (\S+)x the nonlinear\s+MPC's total cost, (\S+)x against (\S+)x on the "
        r"worst start, and (\d+) of 20 settled against (\d+)\s+of 20",
        NOTES,
    )
    assert quoted is not None
    for group, entry, key in ((1, mpc, "total"), (2, koopman, "total"), (3, mpc, "max")):
        assert _close(quoted.group(group), entry["cost_ratio_to_nmpc"][key])
    assert _close(quoted.group(4), koopman["cost_ratio_to_nmpc"]["max"])
    assert int(quoted.group(5)) == mpc["settled"] and int(quoted.group(6)) == koopman["settled"]
    assert mpc["cost_mean"] < koopman["cost_mean"]  # "the learned MPC beats Koopman MPC"
    assert mpc["solve_cpu_ms_median"] < 0.1 and mpc["solve_cpu_ms_p99"] < 0.4


def test_the_nmpc_speed_up_table_and_the_first_plans_are_the_files() -> None:
    files = DOCS / "results" / "mpc"
    rows = _table_with_header("nmpc_c3_after.json")[1]
    for row in rows:
        run = json.loads((files / f"nmpc_c3_{row[0]}.json").read_text("utf-8"))
        it, ms = run["iterations"], run["solve_ms"]
        for quoted, value in zip(
            row[1].split(" / "), (it["median"], it["mean"], it["max"]), strict=True
        ):
            assert _close(quoted, value), row
        for quoted, key in zip(row[2].split(" / "), ("median", "mean", "p99", "max"), strict=True):
            assert _close(quoted, ms[key]), row
        assert _close(row[3], run["total_s"]) and run["solves"] == 82
        assert all(
            _close(q, v) for q, v in zip(row[4].split(", "), run["realized_cost"], strict=True)
        )
    plans = json.loads((files / "nmpc_c3_first_plans.json").read_text("utf-8"))
    quoted = re.search(
        r"infeasible on (\d+) of 20 starts at \|x4\| <= 2, (\d+) at 4, (\d+) at 8", NOTES
    )
    assert quoted is not None
    for group, limit in zip(quoted.groups(), ("2.0", "4.0", "8.0"), strict=True):
        count = plans[limit]["statuses"].count("Infeasible_Problem_Detected")
        assert int(group) == count
    assert _close("9.36", max(plans["inf"]["planned_peak_x4"]))


def _section(title: str) -> str:
    """The text of the ``###`` section whose heading starts with ``title``."""
    start = NOTES.index(f"### {title}")
    return NOTES[start : NOTES.index("\n### ", start + 4)]


def test_the_hold_probe_tables_and_sentences_are_the_file() -> None:
    files = DOCS / "results" / "mpc"
    probe = json.loads((files / "c3_hold_probe.json").read_text("utf-8"))
    assert probe["command"].startswith("python benchmarks/mpc_hold_probe.py")
    first = probe["first_solve"]
    plan, v_held, u_held = first["qp_linearised"], first["plant_v_held"], first["plant_u_held"]
    quoted = re.search(
        r"takes x4 (\S+) rad/s past the plan at the first move end and (\S+)\s+rad/s past "
        r"it at the second, (\S+) past the limit",
        _section("Why the learned MPC left"),
    )
    assert _close(quoted.group(1), plan[0] - u_held[0])  # x4 < 0 here: past means below
    assert _close(quoted.group(2), plan[1] - u_held[1])
    assert _close(quoted.group(3), -u_held[1] - 10.0)
    assert plan[1] > -10.0 and u_held[1] < -10.0 < v_held[1] + 0.5
    rows = _table_after("c3_hold_probe.json")
    keys = ["qp_linearised", "model_rollout", "plant_v_held", "plant_u_held"]
    assert len(rows) == len(keys)
    for row, key in zip(rows, keys, strict=True):
        assert all(_close(q, v) for q, v in zip(row[1:], first[key], strict=True)), row
    assert first["first_input"] == -5.0
    text = _section("Why the learned MPC left")
    assert f"Only one start (number {first['start']} of" in text
    assert probe["closed_loop"]["u"]["starts_over_limit"] == [first["start"]]
    # The second table: per hold, the first-move errors, violation, fallbacks, inside a move.
    table = text[text.index("| hold |") :].split("\n\n")[0].splitlines()[2:]
    for line in table:
        cells = [c.strip() for c in line.strip("|").split("|")]
        loop = probe["closed_loop"][cells[0].split()[0]]
        errors = loop["first_move_x4_error"]
        for q, k in zip(cells[1].split(" / "), ("median", "p99", "max"), strict=True):
            assert _close(q, errors[k]), cells
        assert _close(cells[2], loop["x4_over_limit_max"]), cells
        assert int(cells[3]) == loop["fallback_samples"], cells
        assert _close(cells[4], loop["inside_move_over_ends_max"]), cells
    costs = re.search(r"costs\s+a\s+little\s+more,\s+(\S+)\s+against\s+(\S+)\s+\(mean", text)
    assert costs is not None
    assert _close(costs.group(1), probe["c1_cost_mean"]["v"])
    assert _close(costs.group(2), probe["c1_cost_mean"]["u"])
    assert probe["c1_cost_mean"]["v"] > probe["c1_cost_mean"]["u"]  # "a little more"
    c1 = json.loads((DOCS / "results/mpc/c1_control_recipe_hold_v.json").read_text("utf-8"))
    assert "--mpc-hold v" in c1["command"]
    assert round(c1["mpc"]["cost_mean"], 2) == float(costs.group(1))  # the probe's, through the CLI
    assert (
        round(c1["mpc"]["cost_ratio_to_nmpc"]["total"], 3) == 1.004 and c1["mpc"]["settled"] == 20
    )
    assert "1.004x the nonlinear MPC's against 1.003x" in " ".join(text.split())


def test_the_hold_v_targets_are_the_file() -> None:
    files = DOCS / "results" / "mpc"
    held = json.loads((files / "c3_control_recipe_x4_limit_10_hold_v.json").read_text("utf-8"))
    before = json.loads((files / "c3_control_recipe_x4_limit_10.json").read_text("utf-8"))
    probe = json.loads((files / "c3_hold_probe.json").read_text("utf-8"))
    assert "--mpc-hold v" in held["command"]
    text = _section("Why the learned MPC left")
    mpc, ratio = held["mpc"], held["mpc"]["cost_ratio_to_nmpc"]
    quoted = re.search(
        r"met in total \((\S+)x\) and on the median start\s+\((\S+)x\), not on the worst "
        r"\((\S+)x, against (\S+)x holding u\)",
        text,
    )
    assert quoted is not None
    for group, value in zip(
        quoted.groups(),
        (ratio["total"], ratio["median"], ratio["max"], before["mpc"]["cost_ratio_to_nmpc"]["max"]),
        strict=True,
    ):
        assert _close(group, value)
    assert ratio["total"] <= 1.05 and mpc["u_violation_max"] == 0.0
    assert mpc["x_violation_pct_max"]["3"] <= 1.0 and mpc["fallbacks"] == 0
    assert before["mpc"]["x_violation_pct_max"]["3"] > 1.0  # what holding v fixed
    assert _close(
        re.search(r"at\s+most (\S+) rad/s", text).group(1), probe["closed_loop"]["v"]["x4_abs_max"]
    )
    margin = 10.0 - probe["closed_loop"]["v"]["x4_abs_max"]
    assert f"largest |x4| was {margin:.2f} rad/s inside the limit" in " ".join(text.split())
    assert _close("0.8700", before["mpc"]["x_violation_max"]["3"])
    assert _close("0.8700", probe["closed_loop"]["u"]["x4_over_limit_max"])  # the same model
    beats = re.search(r"beats Koopman MPC on cost: met, (\S+) against (\S+);", text)
    assert _close(beats.group(1), mpc["cost_mean"]) and _close(
        beats.group(2), held["koopman"]["cost_mean"]
    )
    settled = re.search(r"\((\d+) of 20, against (\d+) holding u and (\d+) for the", text)
    assert [int(g) for g in settled.groups()] == [
        mpc["settled"],
        before["mpc"]["settled"],
        held["nmpc"]["settled"],
    ]
    assert _close(
        re.search(r"hold v, (\S+) rad/s p99\s+here\)", text).group(1),
        probe["closed_loop"]["v"]["first_move_x4_error"]["p99"],
    )
    for name in ("koopman", "linear", "nmpc"):  # "the first file's in cost and violations"
        assert held[name]["cost_mean"] == before[name]["cost_mean"]
        assert held[name]["x_violation_max"] == before[name]["x_violation_max"]


def _arm_section() -> str:
    start = NOTES.index("## The two-link arm with a joint-speed limit")
    return NOTES[start : NOTES.index("\n## ", start + 4)]


def test_the_arm_sentences_are_the_files() -> None:
    files = DOCS / "results" / "mpc"
    a15, a25, plans, held = (
        json.loads((files / f"{name}.json").read_text("utf-8"))
        for name in (
            "arm_control_recipe_dq1_limit_1p5",
            "arm_control_recipe_dq1_limit_2p5",
            "nmpc_arm_first_plans",
            "arm_hold_probe",
        )
    )
    text = " ".join(_arm_section().split())  # one line: sentences wrap anywhere
    assert "--system arm" in a15["command"] and "--x-limit dq1 1.5" in a15["command"]
    assert "--x-limit dq1 2.5" in a25["command"]

    def infeasible(limit: str) -> int:
        return plans[limit]["statuses"].count("Infeasible_Problem_Detected")

    quoted = re.search(
        r"too \((\S+) rad/s over, (\d+) of its 2000 solves not optimal\), though its first "
        r"plans hold it from all but (\d+) of the 20 starts",
        text,
    )
    nmpc15 = a15["nmpc"]
    assert _close(quoted.group(1), nmpc15["x_violation_max"]["2"])
    assert int(quoted.group(2)) == nmpc15["failures"] and int(quoted.group(3)) == infeasible("1.5")
    assert f"fallback law on {a15['mpc']['fallbacks']} of the 20 000 samples" in text
    peaks = plans["inf"]["planned_peak_dq1"]
    quoted = re.search(r"first plans peak at (\S+) rad/s, so \|dq1\| <= 2.5 binds on (\d+)", text)
    assert _close(quoted.group(1), max(peaks)) and int(quoted.group(2)) == sum(
        p > 2.5 for p in peaks
    )
    assert infeasible("2.0") == 0 and infeasible("inf") == 0
    mpc, ratio = a25["mpc"], a25["mpc"]["cost_ratio_to_nmpc"]
    quoted = re.search(r"missed, (\S+)x in total \((\S+)x on the median start\)", text)
    assert _close(quoted.group(1), ratio["total"]) and _close(quoted.group(2), ratio["median"])
    assert ratio["total"] > 1.05 and a25["nmpc"]["failures"] == 0
    assert 2 * a25["nmpc"]["cost_mean"] < mpc["cost_mean"]  # "costs less than half"
    quoted = re.search(r"width: missed, (\S+) %, and the loops ran the fallback law", text)
    assert _close(quoted.group(1), mpc["x_violation_pct_max"]["2"])
    assert f"on {mpc['fallbacks']} of the 20 000 samples; the nonlinear MPC" in text
    assert f"within {a25['nmpc']['x_violation_pct_max']['2']:.2f} % of the limit's" in text
    quoted = re.search(
        r"missed, (\S+) against (\S+) \(at \|dq1\| <= 1.5 met, (\S+) against (\S+)\); both "
        r"beat the saturated linear law's (\S+), which settles the most loops \((\d+) of 20\)",
        text,
    )
    for group, value in zip(
        quoted.groups()[:5],
        (mpc, a25["koopman"], a15["mpc"], a15["koopman"], a25["linear"]),
        strict=True,
    ):
        assert _close(group, value["cost_mean"])
    assert (
        int(quoted.group(6))
        == a25["linear"]["settled"]
        == max(a25[k]["settled"] for k in ("mpc", "koopman", "linear", "nmpc"))
    )
    quoted = re.search(r"20 moves\): met, (\S+) / (\S+) ms wall \(QP CPU (\S+) / (\S+)\)", text)
    keys = ("solve_ms_median", "solve_ms_p99", "solve_cpu_ms_median", "solve_cpu_ms_p99")
    assert all(_close(q, mpc[k]) for q, k in zip(quoted.groups(), keys, strict=True))
    quoted = re.search(r"cost (\S+) against (\S+), (\S+) % against (\S+) % over the limit", text)
    v, u = held["arm_mpc"]["v"], held["arm_mpc"]["u"]
    assert _close(quoted.group(1), v["cost_mean"]) and _close(quoted.group(2), u["cost_mean"])
    assert _close(quoted.group(3), v["x_violation_pct_max"]["2"])
    assert _close(quoted.group(4), u["x_violation_pct_max"]["2"])
    assert u["cost_mean"] == mpc["cost_mean"]  # the probe's hold u is the table's learned MPC


def test_the_readmes_mpc_sentence_is_the_summary_rows_files() -> None:
    """README "Constrained control": within 5 % of NMPC on C1 and C3, below Koopman MPC."""
    root = Path(__file__).resolve().parents[1]
    readme = " ".join((root / "README.md").read_text(encoding="utf-8").split())
    assert "costs within 5 % of the true model's nonlinear MPC on C1" in readme
    files = json.loads((root / "docs/results/summary.json").read_text(encoding="utf-8"))["files"]
    for key in ("c1-mpc", "c3-mpc"):
        record = json.loads((root / files[key]).read_text(encoding="utf-8"))
        learned = record["mpc"]["cost_ratio_to_nmpc"]["total"]
        assert learned <= 1.05 and learned < record["koopman"]["cost_ratio_to_nmpc"]["total"]
        assert record["mpc"]["u_violation_max"] == 0.0
    c3 = json.loads((root / files["c3-mpc"]).read_text(encoding="utf-8"))["mpc"]
    assert max(c3["x_violation_pct_max"].values()) <= 1.0  # the limit held
    arm = json.loads((root / files["arm-mpc"]).read_text(encoding="utf-8"))["mpc"]
    ratio = _exact_law_ratio()
    assert (
        f"On the arm it costs {arm['cost_ratio_to_nmpc']['total']:.2f}x: there the same MPC on "
        f"the arm's exact linearization costs {ratio:.2f}x"
    ) in readme


def test_the_default_arm_sentences_are_the_files() -> None:
    """The arm on the model trained with flinn's defaults: its training, its closed loop
    with the default poles, and the verdicts quoted at |dq1| <= 2.5."""
    files = DOCS / "results" / "mpc"
    run = files / "arm_default_run"
    summary = json.loads((run / "summary.json").read_text("utf-8"))
    record = json.loads((run / "control.json").read_text("utf-8"))
    control = json.loads((files / "arm_default_control.json").read_text("utf-8"))
    a25 = json.loads((files / "arm_default_dq1_limit_2p5.json").read_text("utf-8"))
    weak = json.loads((files / "arm_control_recipe_dq1_limit_2p5.json").read_text("utf-8"))
    text = " ".join(NOTES.split())
    assert "epochs = 100" in (run / "config.toml").read_text("utf-8")
    assert summary["epochs_run"] == 100 and record["first_epochs"] == 100
    assert record["a5"] == 0.01 and record["rounds"] == 2 and record["round_epochs"] == 26
    quoted = re.search(r"validates at (\S+) after ([\d,]+) s", text)
    assert _close(quoted.group(1), summary["best_validation_error"])
    assert int(quoted.group(2).replace(",", "")) == round(summary["seconds"])
    assert control["poles_continuous"] == [[-2.0, 0.0], [-2.5, 0.0]] * 2
    scenarios = control["scenarios"]
    settled = [scenarios[s]["learned"]["settled_fraction"] for s in ("origin", "equilibrium")]
    assert f"settles {settled[0]:.0%} of the loops at the origin and {settled[1]:.0%}" in text
    ratios = [
        scenarios[s]["learned_vs_exact"]["settling_time_median"] for s in ("origin", "equilibrium")
    ]
    assert f"at {ratios[0]:.2f}x and {ratios[1]:.2f}x the exact law's" in text
    assert all(scenarios[s]["analytic_wrong"]["settled_fraction"] == 0 for s in scenarios)
    mpc = a25["mpc"]
    assert f"limit by {mpc['x_violation_pct_max']['2']:.2f} % of its width" in text
    assert f"(the weaker model: {weak['mpc']['x_violation_pct_max']['2']:.2f} %" in text
    assert mpc["fallbacks"] == 0 and "never falls back (0 of the 20 000 samples)" in text
    assert f"costs {mpc['cost_ratio_to_nmpc']['total']:.3f}x the nonlinear MPC" in text
    assert mpc["cost_mean"] > a25["koopman"]["cost_mean"] > a25["linear"]["cost_mean"]
    assert f"settles {mpc['settled']} of 20 loops in the 5 s" in text


def test_the_arm_hold_sentences_are_the_files() -> None:
    files = DOCS / "results" / "mpc"
    held_v, held_u = (
        json.loads((files / f"arm_default_dq1_limit_2p5{tail}.json").read_text("utf-8"))
        for tail in ("", "_hold_u")
    )
    assert "--mpc-hold u" in held_u["command"] and "--mpc-hold" not in held_v["command"]
    text = " ".join(NOTES.split())
    u, v = held_u["mpc"], held_v["mpc"]
    assert (
        f"costs {u['cost_ratio_to_nmpc']['total']:.3f}x the nonlinear MPC (holding `v`: "
        f"{v['cost_ratio_to_nmpc']['total']:.3f}x)" in text
    )
    assert u["cost_mean"] < held_u["koopman"]["cost_mean"]
    assert u["cost_mean"] < held_u["linear"]["cost_mean"]
    assert f"settles {u['settled']} of 20;" in text
    assert f"limit by {u['x_violation_pct_max']['2']:.2f} % of its width" in text
    assert f"kept it to {v['x_violation_pct_max']['2']:.2f} %" in text
    for name in ("koopman", "linear", "nmpc"):  # the other rows are the same runs
        assert held_u[name]["cost_mean"] == held_v[name]["cost_mean"]
    c3 = json.loads((files / "c3_control_recipe_x4_limit_10.json").read_text("utf-8"))
    assert f"left |x4| <= 10 by {c3['mpc']['x_violation_pct_max']['3']:.2f} %" in text


def _exact_row(name: str, entry: dict, nmpc_cost: float | None) -> str:
    """A row of the exact-linearization table, as the notes write it."""
    x, pct = entry["x_violation_max"]["2"], entry["x_violation_pct_max"]["2"]
    ratio = "1" if nmpc_cost is None else f"{entry['cost_mean'] / nmpc_cost:.3f}"
    s = entry["settling_median_s"]
    settling = "never" if s is None or s == float("inf") else f"{s:.3g} s"
    return (
        f"| {name} | {entry['cost_mean']:.2f} | {ratio} | {entry['u_violation_max']:.3g} | "
        f"{x:.3g} ({pct:.2f} %) | {entry['settled']}/20 | {settling} | "
        f"{entry['offset_max']:.2g} | {entry['fallbacks']} |"
    )


def test_the_exact_linearization_table_and_sentences_are_the_file() -> None:
    result = _result("arm_exact_maps_dq1_limit_2p5")
    assert result["command"].startswith("python benchmarks/mpc_exact_maps.py --limit 2.5")
    frozen, tangent = result["exact_hold_v_frozen"], result["exact_hold_v_tangent"]
    assert "nmpc" not in tangent  # the nonlinear MPC ran once, beside the frozen row
    nmpc = frozen["nmpc"]["cost_mean"]
    rows = [
        _exact_row("MPC, input model frozen", frozen["mpc"], nmpc),
        _exact_row("MPC, input model tangent", tangent["mpc"], nmpc),
        _exact_row("saturated linear law", frozen["linear"], nmpc),
        _exact_row("nonlinear MPC (true model)", frozen["nmpc"], None),
    ]
    for row in rows:
        assert row in NOTES, row
    text = " ".join(NOTES.split())
    assert f"yet it cost {frozen['mpc']['cost_mean'] / nmpc:.2f}x the nonlinear MPC" in text
    t = tangent["mpc"]
    assert f"now costs {t['cost_mean'] / nmpc:.3f}x the nonlinear MPC of the arm" in text
    assert f"settles as many loops ({t['settled']} of 20)" in text
    assert t["settled"] == frozen["nmpc"]["settled"]
    assert f"within {t['x_violation_pct_max']['2']:.2f} % of the limit's width" in text
    assert f"the same law costs {t['cost_mean'] / nmpc:.3f}x" in text
    assert t["cost_mean"] / nmpc <= 1.05 and t["x_violation_pct_max"]["2"] <= 1.0
    assert t["u_violation_max"] == 0.0 and t["fallbacks"] == 0


def test_the_tangent_changes_c1_and_c3_little_and_the_arm_much() -> None:
    text = " ".join(NOTES.split())
    assert "the tangent changes C1 and C3 by under 0.2 %" in text
    for frozen, tangent in (
        ("c1_control_recipe_hold_v", "c1_control_recipe_tangent"),
        ("c3_control_recipe_x4_limit_10_hold_v", "c3_control_recipe_x4_limit_10_tangent"),
    ):
        before, after = (_result(name)["mpc"]["cost_mean"] for name in (frozen, tangent))
        assert abs(after / before - 1.0) < 0.002, (frozen, before, after)
    c1, c3 = (
        _result(name)
        for name in ("c1_control_recipe_tangent", "c3_control_recipe_x4_limit_10_tangent")
    )
    ratios = [r["mpc"]["cost_ratio_to_nmpc"]["total"] for r in (c1, c3)]
    assert f"there: {ratios[0]:.3f}x and {ratios[1]:.3f}x the nonlinear MPC in total" in text
    for record in (c1, c3):
        mpc = record["mpc"]
        assert mpc["cost_ratio_to_nmpc"]["total"] <= 1.05 and mpc["u_violation_max"] == 0.0
        assert all(v == 0.0 for v in mpc["x_violation_max"].values())
        assert mpc["cost_mean"] < record["koopman"]["cost_mean"]
    new, old = (_result(f"arm_default_dq1_limit_2p5{tail}") for tail in ("_tangent", ""))
    assert "--mpc-hold" not in new["command"] and "--mpc-input-model" not in new["command"]
    m = new["mpc"]
    assert (
        f"now costs {m['cost_ratio_to_nmpc']['total']:.3f}x the nonlinear MPC (frozen: "
        f"{old['mpc']['cost_ratio_to_nmpc']['total']:.3f}x)" in text
    )
    assert f"({m['cost_mean']:.2f} against {new['koopman']['cost_mean']:.2f})" in text
    assert m["cost_mean"] < new["koopman"]["cost_mean"]
    assert m["cost_mean"] > new["linear"]["cost_mean"]
    assert f"not the saturated linear law ({new['linear']['cost_mean']:.2f})" in text
    assert f"limit by {m['x_violation_pct_max']['2']:.2f} % of its width, never falling" in text
    assert m["fallbacks"] == 0


def test_the_exact_linearization_hold_u_sentence_is_the_file() -> None:
    held_u = _result("arm_exact_maps_dq1_limit_2p5_hold_u")
    first = _result("arm_exact_maps_dq1_limit_2p5")
    assert "--holds u" in held_u["command"] and "--no-nmpc" in held_u["command"]
    nmpc = first["exact_hold_v_frozen"]["nmpc"]["cost_mean"]
    t, f = (held_u[f"exact_hold_u_{kind}"]["mpc"] for kind in ("tangent", "frozen"))
    text = " ".join(NOTES.split())
    assert (
        f"tangent {t['cost_mean'] / nmpc:.3f}x and {t['x_violation_pct_max']['2']:.2f} % of the "
        f"width, frozen {f['cost_mean'] / nmpc:.3f}x and {f['x_violation_pct_max']['2']:.2f} %"
    ) in text


def test_the_plant_sentences_are_the_file() -> None:
    result = _result("reacher_q1dot_limit_3")
    assert "--plant gymnasium:Reacher-v5" in result["command"] and "nmpc" not in result
    assert "no known model, so no nonlinear MPC" in result["notes"][0]
    m, lin, k = result["mpc"], result["linear"], result["koopman"]
    text = " ".join(NOTES.split())
    assert all(r["settled"] == 20 and r["u_violation_max"] == 0 for r in (m, lin, k))
    assert (
        f"holds the speed limit to {m['x_violation_pct_max']['2']:.2f} % of its width where "
        f"the saturated linear law, which ignores it, leaves it by "
        f"{lin['x_violation_pct_max']['2']:.2f} %"
    ) in text
    assert f"({lin['cost_mean']:.2f} against the learned MPC's {m['cost_mean']:.2f})" in text
    assert lin["cost_mean"] < min(m["cost_mean"], k["cost_mean"])
    assert f"ties with the learned MPC here ({k['cost_mean']:.2f})" in text
    assert abs(k["cost_mean"] / m["cost_mean"] - 1) < 0.01


def test_where_it_stands_is_the_tangent_files() -> None:
    c1, c3, arm = (
        _result(f"{name}_tangent")["mpc"]
        for name in (
            "c1_control_recipe",
            "c3_control_recipe_x4_limit_10",
            "arm_default_dq1_limit_2p5",
        )
    )
    law = _exact_law_ratio()
    text = " ".join(NOTES.split())
    assert (
        f"costs {c1['cost_ratio_to_nmpc']['total']:.3f}x the nonlinear MPC on C1 and "
        f"{c3['cost_ratio_to_nmpc']['total']:.3f}x on C3, and stays inside every limit there"
    ) in text
    assert c3["x_violation_max"]["3"] == 0.0 and c1["u_violation_max"] == c3["u_violation_max"] == 0
    assert f"On the arm it costs {arm['cost_ratio_to_nmpc']['total']:.3f}x" in text
    assert f"exact linearization costs {law:.3f}x, so what misses" in text


def test_the_tight_arm_limit_sentence_is_the_file() -> None:
    new, old = (_result(f"arm_default_dq1_limit_1p5{tail}") for tail in ("_tangent", ""))
    m, text = new["mpc"], " ".join(NOTES.split())
    assert (
        f"brings the cost to {m['cost_ratio_to_nmpc']['total']:.3f}x the nonlinear MPC in total "
        f"(frozen: {old['mpc']['cost_ratio_to_nmpc']['total']:.3f}x)"
    ) in text
    assert f"by {m['x_violation_pct_max']['2']:.2f} % of its width and run the fallback" in text
    assert f"law on {m['fallbacks']} samples" in text
    assert f"leaves it by {new['nmpc']['x_violation_pct_max']['2']:.0f} %" in text
