"""docs/prior.md quotes its numbers from committed files: every marked table is its file's
rendering, and the summary table is what docs/results/prior/summarize.py computes from the
``flinn evaluate`` files beside it."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import re
from pathlib import Path

import numpy as np

from flinn.evaluation.report import update_results_tables
from flinn.systems import C1
from flinn.training.recipes import TUNED

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "prior.md"
RESULTS = ROOT / "docs" / "results" / "prior"


def test_the_doc_tables_are_their_files() -> None:
    text = DOC.read_text(encoding="utf-8")
    assert "<!-- table: docs/results/prior/summary.json -->" in text
    assert update_results_tables(text, ROOT) == text, "docs/prior.md differs from its files"


def _script(name: str, path: Path):  # noqa: ANN202
    """The results script at ``path``, imported as module ``name``."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_summary_is_computed_from_the_evaluations() -> None:
    module = _script("prior_summary", RESULTS / "summarize.py")
    stored = json.loads((RESULTS / "summary.json").read_text())
    assert stored == json.loads(json.dumps(module.summary()))
    for row in stored["rows"]:  # the ratios are the quoted errors' own
        assert abs(row[7] - row[4] / row[5]) <= 1e-12 * row[7]
        assert abs(row[8] - row[4] / row[6]) <= 1e-12 * row[8]


def test_the_ramp_tables_are_computed_from_their_files() -> None:
    module = _script("ramp_summary", RESULTS / "ramp" / "summarize.py")
    for name, make in module.TABLES.items():
        stored = json.loads((RESULTS / "ramp" / name).read_text())
        assert stored == json.loads(json.dumps(make())), name
        assert f"<!-- table: docs/results/prior/ramp/{name} -->" in (
            DOC.read_text(encoding="utf-8") + (ROOT / "docs" / "fixed_point.md").read_text()
        ), name


def _rows(name: str) -> list[list]:
    return json.loads((RESULTS / "ramp" / name).read_text())["rows"]


def test_what_the_ramp_section_says_of_the_untrained_prior() -> None:
    rows = _rows("untrained.json")
    assert {r[0] for r in rows} == {"C1", "C2", "C3"}
    # "to within 5 %, at every horizon" with the ramp; "2-9.5x worse" with the hold on C1, C3
    assert max(r[7] for r in rows) <= 1.0515  # "at most 5 % above it (1.051x at worst)"
    held = [r[6] for r in rows if r[0] in ("C1", "C3")]
    assert 1.2 < min(held) and 9.4 < max(held) < 9.55  # "1.2-9.5x above it"


def _cells(name: str, system: str, column: int) -> dict[tuple[float, str], float]:
    return {(r[2], r[3]): r[column] for r in _rows(name) if r[0] == system}


def test_what_the_ramp_section_says_of_the_trained_priors() -> None:
    c1_analytic, c1_default = _cells("summary.json", "C1", 7), _cells("summary.json", "C1", 8)
    assert max(c1_analytic.values()) < 0.49 and min(c1_analytic.values()) > 0.105
    analytic = json.loads((ROOT / "docs/results/defaults/c1-seed0.json").read_text())["analytic"]
    for seed in range(3):  # "every seed below it everywhere"
        mine = json.loads((RESULTS / "ramp" / f"c1-seed{seed}.json").read_text())
        ratio = np.asarray(mine["mean_abs_error"]["foh"]) / np.asarray(analytic["mean_abs_error"])
        assert ratio.max() < 1.0, seed
    above = {k for k, v in c1_default.items() if v > 1}
    assert above == {(1.0, "x2"), (2.0, "x1"), (2.0, "x2")}
    free = {(r[3], r[4]): r[7] for r in _rows("free.json") if r[0] == "C1"}
    assert {k for k, v in free.items() if v > 1} == {(0.1, "x2")}
    c2 = _cells("summary.json", "C2", 7)
    assert {k for k, v in c2.items() if v > 1} == {(0.1, "x3")}
    assert all(
        0.069 < v < 0.125 for (t, s), v in _cells("summary.json", "C2", 8).items() if s == "x1"
    )
    c3 = _cells("summary.json", "C3", 7)
    assert {k for k, v in c3.items() if v > 1} == {(0.1, "x1"), (0.1, "x2")}
    c3_default = _cells("summary.json", "C3", 8)
    assert {k for k, v in c3_default.items() if v < 1} == {(0.1, "x1"), (0.1, "x2")}
    times = {(r[0], r[1]): r[9] for r in _rows("runs.json")}
    assert (
        1.95
        < min(v for k, v in times.items() if k[0] == "C1")
        <= max(v for k, v in times.items() if k[0] == "C1")
        < 2.45
    )


def test_what_fixed_point_section_6_says() -> None:
    rows = {(r[0], r[1]): r for r in _rows("no_prior.json")}
    hold, ramp = rows[("exact linearization", "hold")], rows[("exact linearization", "ramp")]
    assert 25 < hold[2] / ramp[2] < 27  # "falls 26x"
    assert max(ramp[3:7]) < 1.3e-3 and max(hold[3:7]) < 0.047
    ordinary = rows[("recipe with the ramp", "ramp")]
    assert 3.8 < min(ordinary[3:7]) and max(ordinary[3:7]) < 6.25


def test_the_c3_variant_and_the_diverging_free_run() -> None:
    analytic = json.loads((ROOT / "docs/results/defaults/c3-seed0.json").read_text())["analytic"]
    variant = json.loads((RESULTS / "ramp" / "variant-c3-a5-0-seed0.json").read_text())
    ratio = variant["mean_abs_error"]["foh"][0][0] / analytic["mean_abs_error"][0][0]
    assert 20.4 < ratio < 20.6  # "x1 at 0.1 s is 20.5x the baseline"
    seed2 = json.loads((RESULTS / "ramp" / "c3-seed2.json").read_text())
    assert 800 < seed2["free_run_mean_abs_error"]["foh"][2][0] < 900  # "x1 846 at 1 s"
    untrained = {(r[1], r[2]): r[7] for r in _rows("untrained.json") if r[0] == "C3"}
    assert 0.7 < untrained[(0.5, "x4")] < 0.78  # "C3's x4 at 0.5 s by a quarter"


def test_the_exact_start_with_the_ramp_leaves_under_the_recipe_step() -> None:
    run = json.loads((ROOT / "docs/results/fixed_point/trainings/ramp-recipe.json").read_text())
    assert run["changes"] == {"model.input_hold": "'foh'", "max_minutes": "15"}
    start, first = run["initial_validation_error"], run["validation_errors"][0]
    assert 1.07 < first < 1.09 and 2900 < first / start < 3100  # "1.08 ... 3,000x the start"
    assert run["epochs_run"] == 60 and run["stopped"] == "early-stop"
    assert 0.285 < run["last_validation_error"] < 0.295
    assert run["best_validation_error"] == start  # the start kept as the best model


def test_what_the_ramp_section_says_of_the_controller() -> None:
    ratios, offsets, tracking = {"origin": [], "equilibrium": []}, [], []
    for seed in range(3):
        path = RESULTS / "ramp" / f"control-c1-seed{seed}.json"
        scenarios = json.loads(path.read_text())["scenarios"]
        for name, scenario in scenarios.items():
            learned, exact = scenario["learned"], scenario["analytic_exact"]
            assert learned["settled_fraction"] == 1.0  # "20 of 20 loops in every scenario"
            if name == "tracking":
                tracking.append(learned["offset_max"])
                continue
            ratios[name].append(learned["settling_time_median_s"] / exact["settling_time_median_s"])
            offsets.append(learned["offset_max"])
    assert 1.40 < max(ratios["origin"]) < 1.415 and 1.065 < max(ratios["equilibrium"]) < 1.08
    assert 4.7e-4 < max(offsets) < 4.9e-4 and 2.9e-3 < max(tracking) < 3.05e-3


def test_the_quoted_training_times() -> None:
    times: dict[str, list[float]] = {}
    for row in _rows("runs.json"):
        times.setdefault(row[0], []).append(row[9])
    assert 3.35 < min(times["C2"]) and max(times["C2"]) < 4.25  # "C2 3.4-4.2x"
    assert 3.45 < min(times["C3"]) and max(times["C3"]) < 4.3  # "C3 3.5-4.3x"
    assert all(len(v) == 3 for v in times.values())  # "over 3 seeds each"


def test_what_the_ramp_section_says_of_c3_in_the_loop() -> None:
    path = RESULTS / "ramp" / "control-c3-seed0.json"
    scenarios = json.loads(path.read_text())["scenarios"]
    origin, eq = scenarios["origin"], scenarios["equilibrium"]
    assert origin["learned"]["settled_fraction"] == 0.95 and eq["learned"]["settled_fraction"] == 1
    for s, ratio in ((origin, 1.14), (eq, 1.13)):
        got = s["learned"]["settling_time_median_s"] / s["analytic_exact"]["settling_time_median_s"]
        assert abs(got - ratio) < 0.005
    assert 0.040 < origin["learned"]["offset_max"] < 0.042
    assert 2.1e-3 < eq["learned"]["offset_max"] < 2.3e-3
    assert 5.0 < eq["learned"]["offset_max"] / eq["analytic_exact"]["offset_max"] < 5.5
    wrong = (origin["analytic_wrong"]["settled_fraction"], eq["analytic_wrong"]["settled_fraction"])
    assert wrong == (0.65, 0.5)


def test_the_exact_start_with_the_ramp_and_the_slow_step() -> None:
    run = json.loads((ROOT / "docs/results/fixed_point/trainings/ramp-slow.json").read_text())
    start = run["initial_validation_error"]
    drift = [v / start - 1.0 for v in run["validation_errors"]]
    assert run["epochs_run"] == 50 and run["stopped"] == "time-budget"
    assert 37.7 < max(drift) < 37.8  # "up to +3,774 %"
    assert 0.05 < drift[-1] < 0.065  # "+5.8 % at the last epoch"
    assert 5.7 < drift[10] < 5.8 and 1.17 < drift[11] < 1.19  # window 400 from epoch 10
    late = drift[12:]
    assert 0.035 < min(late) < 0.045 and 0.65 < max(late) < 0.67  # "between +4 % and +66 %"
    assert run["best_validation_error"] == start


def _horizons() -> dict[tuple[str, str, str, str], list]:
    """The summary's rows by (change, system, model, state), without the seeds column."""
    rows = json.loads((RESULTS / "horizons" / "summary.json").read_text())["rows"]
    return {(r[0], r[1], r[2], r[4]): [*r[:3], *r[4:]] for r in rows}


def _seeds() -> dict[tuple[str, str, str], int]:
    rows = json.loads((RESULTS / "horizons" / "summary.json").read_text())["rows"]
    return {(r[0], r[1], r[2]): r[3] for r in rows}


def _c3_x1_at_01s(stem: str, hold: str, seeds: tuple[int, ...]) -> list[tuple[float, float]]:
    """Per seed: C3's x1 at 0.1 s over the analytic baseline without and with a change."""
    analytic = json.loads((ROOT / "docs/results/defaults/c3-seed0.json").read_text())["analytic"]
    a = analytic["mean_abs_error"][0][0]
    out = []
    for seed in seeds:
        mine = json.loads((RESULTS / "horizons" / f"{stem}-seed{seed}.json").read_text())
        ref = json.loads((RESULTS / "ramp" / f"default-c3-seed{seed}.json").read_text())
        without, with_ = ref["mean_abs_error"]["zoh"][0][0], mine["mean_abs_error"][hold][0][0]
        out.append((round(without / a, 1), round(with_ / a, 1)))
    return out


def test_the_horizons_tables_are_computed_from_their_files() -> None:
    module = _script("horizons_summary", RESULTS / "horizons" / "summarize.py")
    text = DOC.read_text(encoding="utf-8")
    for name, make in module.TABLES.items():
        stored = json.loads((RESULTS / "horizons" / name).read_text())
        assert stored == json.loads(json.dumps(make())), name
        assert f"<!-- table: docs/results/prior/horizons/{name} -->" in text, name
    assert len(_horizons()) == 68  # every variant's file is committed and tabled
    several = {k: v for k, v in _seeds().items() if v != 1}
    assert several == {
        ("the ramp", "C3", "no prior"): 3,
        ("balanced L1", "C3", "no prior"): 3,
        ("SINDYc's model as the prior", "C1", "prior"): 3,
        ("--prior sindyc", "C1", "prior"): 3,
        ("L-BFGS polish", "C3", "no prior"): 3,
        ("multiple shooting, S = 20", "C1", "no prior"): 3,
        ("multiple shooting, S = 20", "C3", "no prior"): 3,
        ("300 runs of 0.2 s", "C1", "no prior"): 3,
        ("100 runs of 0.6 s", "C1", "no prior"): 3,
    }


def test_what_the_horizons_section_says() -> None:
    rows = _horizons()
    balanced = [r for k, r in rows.items() if k[0] == "balanced L1"]
    c3 = rows[("balanced L1", "C3", "prior", "x1")]
    assert (round(c3[9], 1), round(c3[8], 1)) == (17.6, 6.0)  # "from 17.6x to 6.0x"
    c3_np = rows[("balanced L1", "C3", "no prior", "x1")]
    assert (round(c3_np[9], 1), round(c3_np[8], 1)) == (10.1, 8.3)  # three seeds
    assert _c3_x1_at_01s("balanced-default-c3", "zoh", (0, 2)) == [(12.4, 7.4), (8.2, 10.7)]
    ratios = [v for r in balanced for v in r[4:8]]
    assert 0.34 <= min(ratios) and max(ratios) < 2.5  # "0.34-2.5x"
    free = [r[10] for r in balanced if r[1] == "C1" or r[2] == "prior" and r[1] == "C3"]
    assert 0.105 < min(free) and max(free) < 0.72  # "0.11-0.72x"
    free_np = [r[10] for r in balanced if r[1] == "C3" and r[2] == "no prior"]
    assert 0.78 < min(free_np) and max(free_np) < 1.035
    c2 = [r for r in balanced if r[1] == "C2"]
    assert (round(c2[2][8], 1), round(c2[2][9], 1)) == (4.2, 3.4)
    assert 0.78 < min(r[10] for r in c2) and max(r[10] for r in c2) < 2.25
    ramp = {k[1:]: r for k, r in rows.items() if k[0] == "the ramp"}
    assert (
        round(ramp[("C1", "no prior", "x1")][9], 1),
        round(ramp[("C1", "no prior", "x1")][8], 1),
    ) == (4.5, 4.2)
    assert (
        round(ramp[("C3", "no prior", "x1")][9], 1),
        round(ramp[("C3", "no prior", "x1")][8], 1),
    ) == (10.1, 7.9)  # three seeds
    assert _c3_x1_at_01s("ramp-default-c3", "foh", (0, 2)) == [(12.4, 6.7), (8.2, 8.7)]
    others = [
        v for k, r in ramp.items() for i, v in enumerate(r[4:8]) if not (k[2] == "x1" and i == 0)
    ]
    assert 0.7 <= min(others) and max(others) < 1.2  # "the other entries ... 0.7-1.2x"
    assert [round(ramp[("C1", "no prior", s)][10], 2) for s in ("x1", "x2")] == [0.09, 0.26]
    long = [r for k, r in rows.items() if k[0] == "50 minutes"]
    assert (
        0.58 <= min(v for r in long for v in r[4:8]) and max(v for r in long for v in r[4:8]) < 0.98
    )
    assert round(long[0][8]) == 14


def test_the_long_c3_prior_against_the_defaults() -> None:
    run = json.loads((RESULTS / "horizons" / "long-prior-c3-seed0.json").read_text())
    default = json.loads((RESULTS / "ramp" / "default-c3-seed0.json").read_text())
    s, d = run["summary"], default["summary"]
    assert s["epochs_run"] == 106 and round(s["best_validation_error"], 3) == 0.317
    assert round(s["best_validation_error"] / d["best_validation_error"], 1) == 5.6  # "5.6x"
    defaults = ROOT / "docs" / "results" / "defaults"
    mean = np.mean(
        [
            json.loads((defaults / f"c3-seed{k}.json").read_text())["learned"]["mean_abs_error"]
            for k in range(3)
        ],
        axis=0,
    )
    at_2s = np.asarray(run["mean_abs_error"]["foh"])[-1] / mean[-1]
    assert 10 < at_2s.min() and at_2s.max() < 14  # "10-14x the three default seeds' mean"


def test_what_the_horizons_section_says_of_the_penalty_and_the_step() -> None:
    rows = _horizons()
    rows_of_runs = json.loads((RESULTS / "horizons" / "runs.json").read_text())["rows"]
    runs = {r[0]: [*r[:3], *r[4:]] for r in rows_of_runs}  # one seed each: the seed left out
    assert (round(runs["prior_weight 0"][7], 3), runs["prior_weight 0"][8]) == (0.406, 0.4085)
    pw0 = {k[3]: r for k, r in rows.items() if k[0] == "prior_weight 0"}
    assert round(pw0["x1"][8]) == 14
    assert (round(pw0["x3"][4], 1), round(pw0["x4"][4], 1)) == (2.8, 2.5)
    lr = {k[3]: r for k, r in rows.items() if k[0] == "learning rate 0.0067"}
    assert (
        round(runs["learning rate 0.0067"][7], 3) == 0.300 and runs["learning rate 0.0067"][3] == 24
    )
    late = [r[i] for r in lr.values() for i in (6, 7)]
    assert 0.3 < min(late) and max(late) < 1.06  # "0.31-1.06x" at 1 and 2 s
    assert round(lr["x2"][8], 1) == 9.5
    free = json.loads((RESULTS / "horizons" / "lr-prior-c3-seed0.json").read_text())
    x1 = [free["free_run_mean_abs_error"]["foh"][k][0] for k in (2, 3)]
    assert [round(v / 1e27, 1) for v in x1] == [8.8, 8.8]  # "x1 8.8e+27 from 1 s on"


def test_what_the_prior_section_says_of_the_106_epoch_c3_loop() -> None:
    path = RESULTS / "horizons" / "control-long-prior-c3-seed0.json"
    scenarios = json.loads(path.read_text())["scenarios"]
    got = {}
    for name in ("origin", "equilibrium"):
        learned, exact = scenarios[name]["learned"], scenarios[name]["analytic_exact"]
        assert learned["settled_fraction"] == 1.0  # "every loop settles in both scenarios"
        median = learned["settling_time_median_s"] / exact["settling_time_median_s"]
        offset = learned["offset_max"] / exact["offset_max"]
        got[name] = (round(median, 2), round(offset, 1), learned["offset_max"], exact["offset_max"])
    assert got["origin"][:2] == (1.14, 7.4) and got["equilibrium"][:2] == (1.16, 1.4)
    assert [f"{v:.1e}" for v in got["equilibrium"][2:]] == ["6.0e-04", "4.2e-04"]
    assert [f"{v:.1e}" for v in got["origin"][2:]] == ["5.7e-03", "7.6e-04"]


def test_what_the_sindyc_prior_section_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    change = "SINDYc's model as the prior"
    x1, x2 = (_horizons()[(change, "C1", "prior", s)] for s in ("x1", "x2"))
    # [change, system, model, state, / without at 0.1 0.5 1 2, with / an, without / an, free]
    assert (
        f"x1 at 0.1 s is {x1[8]:.4g}x the analytic baseline (the no-prior recipe: {x1[9]:.3g}x;"
        in text
    )
    assert f"and x2 {x2[8]:.4g}x ({x2[9]:.4g}x)" in text
    assert x1[8] <= 2 and x2[8] < 1 and x1[9] > 2  # the target met, the recipe's missed
    ratios = [*x1[4:8], *x2[4:8]]
    assert f"is {min(ratios):.4g}-{max(ratios):.3g}x the no-prior recipe's" in text
    assert max(ratios) < 1
    assert f"free runs at 2 s {x1[10]:.4g}x (x1) and {x2[10]:.4g}x" in text
    runs = [r for r in json.loads((RESULTS / "horizons" / "runs.json").read_text())["rows"]
            if r[0] == change]  # fmt: skip
    assert [r[3] for r in runs] == [0, 1, 2]
    for seed in (1, 2):
        summary = json.loads(
            (RESULTS / "horizons" / f"sindyc-prior-c1-seed{seed}.json").read_text()
        )["summary"]
        assert summary["best_epoch"] == -1  # the start
        assert summary["best_validation_error"] == summary["initial_validation_error"]
    best = [f"{r[8]:.4g}" for r in runs[1:]]
    assert f"validated below the start ({best[0]} and {best[1]})" in text
    s0 = json.loads((RESULTS / "horizons" / "sindyc-prior-c1-seed0.json").read_text())
    untrained = json.loads((RESULTS / "horizons" / "sindyc-untrained-c1-seed0.json").read_text())
    start = untrained["summary"]["validation_error"]["foh"]
    assert f"Seed 0 went from {start:.3g} to {s0['summary']['best_validation_error']:.4g}" in text
    assert abs(start - s0["summary"]["initial_validation_error"]) < 1e-9
    a, b = untrained["mean_abs_error"]["foh"][0][0], s0["mean_abs_error"]["foh"][0][0]
    assert f"x1 {a:.4g}, against {b:.4g} after training" in text
    seconds = [
        json.loads((RESULTS / "horizons" / f"sindyc-prior-c1-seed{k}.json").read_text())["summary"][
            "seconds"
        ]
        for k in (0, 1, 2)
    ]
    without = [
        json.loads((RESULTS / "ramp" / f"default-c1-seed{k}.json").read_text())["summary"][
            "seconds"
        ]
        for k in (0, 1, 2)
    ]
    assert [round(v, 1) for v in seconds] == [r[6] for r in runs]
    assert (
        f"({min(seconds):.0f}-{max(seconds):.0f} s against {min(without):.0f}-{max(without):.0f} s)"
        in text
    )
    ratio = [a / b for a, b in zip(seconds, without, strict=True)]
    assert f"Time: {min(ratio):.1f}-{max(ratio):.1f}x the recipe's seconds" in text
    c3 = json.loads((RESULTS / "horizons" / "sindyc" / "c3-seed0-run.json").read_text())["summary"]
    assert f"validates at {c3['initial_validation_error']:,.0f} before the first step" in text
    assert f"at {c3['best_validation_error']:,.0f} after {c3['epochs_run']} epochs" in text
    for seed in (0, 1, 2):  # each run's prior file is the committed one
        run = json.loads((RESULTS / "horizons" / f"sindyc-prior-c1-seed{seed}.json").read_text())
        digest = run["prior"].rsplit(":sha256:", 1)[1]
        path = RESULTS / "horizons" / "sindyc" / f"c1-seed{seed}.py"
        assert hashlib.sha256(path.read_bytes()).hexdigest() == digest


def test_what_the_prior_sindyc_section_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    change = "--prior sindyc"
    x1, x2 = (_horizons()[(change, "C1", "prior", s)] for s in ("x1", "x2"))
    bench = _horizons()[("SINDYc's model as the prior", "C1", "prior", "x1")]
    assert f"x1 at 0.1 s is {x1[8]:.4g}x the analytic baseline (the benchmark's fit: " in text
    assert f"fit: {bench[8]:.4g}x) and x2 {x2[8]:.4g}x" in text
    ratios = [*x1[4:8], *x2[4:8]]
    assert f"is {min(ratios):.4g}-{max(ratios):.3g}x the no-prior recipe's" in text
    assert max(ratios) < 1
    assert f"free runs at 2 s {x1[10]:.4g}x (x1) and {x2[10]:.4g}x (x2)" in text
    summaries = [
        json.loads((RESULTS / "horizons" / f"sindyc-cli-c1-seed{k}.json").read_text())["summary"]
        for k in (0, 1, 2)
    ]
    assert all(s["best_epoch"] == -1 for s in summaries)  # every seed kept the start
    best = ", ".join(f"{s['best_validation_error']:.4g}" for s in summaries[:2])
    assert f"(best validation {best} and {summaries[2]['best_validation_error']:.4g}, all" in text
    epochs = [s["epochs_run"] for s in summaries]
    assert f"({min(epochs)}-{max(epochs)} epochs," in text
    without = [
        json.loads((RESULTS / "ramp" / f"default-c1-seed{k}.json").read_text())["summary"]
        for k in (0, 1, 2)
    ]
    times = [s["seconds"] / w["seconds"] for s, w in zip(summaries, without, strict=True)]
    assert f"{min(times):.1f}-{max(times):.1f}x the recipe's seconds" in text
    v0, w0 = summaries[0]["best_validation_error"], without[0]["best_validation_error"]
    assert v0 > w0 and f"validates at {v0:.4g} against the no-prior recipe's {w0:.4g}" in text
    for seed in (0, 1, 2):  # each run's prior.py is the committed one
        run = json.loads((RESULTS / "horizons" / f"sindyc-cli-c1-seed{seed}.json").read_text())
        path = RESULTS / "horizons" / "sindyc-cli" / f"c1-seed{seed}.py"
        assert hashlib.sha256(path.read_bytes()).hexdigest() == run["prior"].rsplit(":", 1)[1]


def test_what_the_pendulum_bullet_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    where = RESULTS / "pendulum"
    prior = json.loads((where / "run-sindyc-prior.json").read_text())
    plain = json.loads((where / "run-no-prior.json").read_text())
    assert f"validates at {prior['initial_validation_error']:.4g} before training" in text
    assert (
        f"ends at {prior['best_validation_error']:.4g} after {prior['epochs_run']} epochs, "
        f"against {plain['best_validation_error']:.4g} after {plain['epochs_run']} epochs" in text
    )
    assert prior["best_validation_error"] > plain["best_validation_error"]
    with_prior, without = (
        np.asarray(
            json.loads((where / f"evaluate-{k}.json").read_text())["learned"]["mean_abs_error"]
        )
        for k in ("sindyc-prior", "no-prior")
    )
    ratio = with_prior / without  # (horizons 0.1 0.5 1 2, states theta omega)
    assert f"better at 0.1 s ({ratio[0, 0]:.4g}x theta, {ratio[0, 1]:.4g}x omega)" in text
    assert f"worse from 0.5 s on ({ratio[1:].min():.4g}-{ratio[1:].max():.3g}x)" in text
    assert (ratio[0] < 1).all() and (ratio[1:] > 1).all()
    fitted = [ln for ln in (where / "prior.py").read_text().splitlines() if ln.startswith("#  ")]
    assert "-9.557 sin(1 x0)" in fitted[1] and "-0.469 x1" in fitted[1]
    assert "an `omega'` equation of 36 terms" in text and fitted[1].count(" + ") + 1 == 36


def test_the_pendulum_loops_the_bullet_quotes() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    medians = {}
    for name in ("sindyc-prior", "no-prior"):
        found = json.loads((RESULTS / "pendulum" / f"control-{name}.json").read_text())
        assert len(found["initial_states"]) == 20
        loops = [found["scenarios"][k]["learned"] for k in ("origin", "equilibrium")]
        assert all(loop["settled_fraction"] == 1.0 for loop in loops)
        medians[name] = [f"{loop['settling_time_median_s']:.4g}" for loop in loops]
    a, b = medians["sindyc-prior"], medians["no-prior"]
    assert f"times of {a[0]} and {a[1]} s (the prior model) against {b[0]} and {b[1]} s" in text


def _polish_rows() -> dict[tuple[str, int, float], list]:
    rows = json.loads((RESULTS / "polish" / "summary.json").read_text())["rows"]
    return {(r[0], r[1], r[2]): r for r in rows}


def test_the_polish_table_is_computed_from_its_logs() -> None:
    module = _script("polish_summary", RESULTS / "polish" / "summarize.py")
    stored = json.loads((RESULTS / "polish" / "summary.json").read_text())
    assert stored == json.loads(json.dumps(module.table()))
    assert len(stored["rows"]) == 10
    for path in (RESULTS / "polish").glob("c*-seed*.json"):  # the selection never lost
        log = json.loads(path.read_text())
        vals = [r["validation_error"] for r in log["log"]]
        assert log["best_validation_error"] == min(vals) <= vals[0]


def test_what_the_polish_section_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    rows = _polish_rows()
    starts = [json.loads((RESULTS / "polish" / f"{s}-seed0.json").read_text())["log"][0]
              for s in ("c1", "c2", "c3")]  # fmt: skip
    rest = [f"{r['loss'] - 1:.5f}" for r in starts]
    assert f"the total less 1 is {rest[0]} on C1, {rest[1]} on C2 and {rest[2]} on C3" in text
    c1 = [rows[("C1", k, 1.0)] for k in (0, 1)]
    assert all(r[7] == "the start" and r[4] > r[3] for r in c1)
    assert f"falls by {-c1[0][6]:.3g} and {-c1[1][6]:.3g}" in text
    assert (
        f"to {c1[0][4]:.4g} and {c1[1][4]:.4g} at best (from {c1[0][3]:.4g} and {c1[1][3]:.4g})"
        in text
    )
    stuck, stepped = rows[("C1", 2, 1.0)], rows[("C1", 2, 0.01)]
    assert stuck[6] == 0 and stuck[3] == stuck[4] == stuck[5]  # no step at all
    assert stepped[4] > stepped[3]
    assert f"rose from {stepped[3]:.4g} to {stepped[4]:.4g}" in text
    c2 = [rows[("C2", k, 1.0)] for k in (0, 1, 2)]
    falls = ", ".join(f"{100 * (1 - r[4] / r[3]):.1f} %" for r in c2[:2])
    assert f"by {falls} and {100 * (1 - c2[2][4] / c2[2][3]):.1f} %" in text
    c3 = [rows[("C3", k, 1.0)] for k in (0, 1, 2)]
    quoted = ", ".join(f"{r[3]:.4g} to {r[4]:.4g}" for r in c3)
    assert f"({quoted})" in text
    changes = [-r[6] for r in c3]
    assert f"by {min(changes):.3g}-{max(changes):.3g}, which is" in text
    l1 = json.loads((RESULTS / "polish" / "c3-seed0.json").read_text())["log"][0]["loss"] - 1
    shares = [100 * -r[6] / l1 for r in c3]
    assert f"which is {min(shares):.0f}-{max(shares):.0f} % of its L1" in text


def test_what_the_polish_test_set_bullets_say() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    h = _horizons()
    c2 = [h[("L-BFGS polish", "C2", "no prior", s)] for s in ("x1", "x2", "x3")]
    a1 = [v for r in c2 for v in r[4:8]]
    assert f"Algorithm 1 moves {min(a1):.4g}-{max(a1):.4g}x the recipe's" in text
    assert f"x1 stays {c2[0][8]:.4g}x the analytic baseline at 0.1 s" in text
    free = [r[10] for r in c2]
    assert min(free) > 1 and f"is {min(free):.4g}-{max(free):.4g}x the recipe's at 2 s" in text
    c3 = [h[("L-BFGS polish", "C3", "no prior", s)] for s in ("x1", "x2", "x3", "x4")]
    assert f"x1 at 0.1 s is {c3[0][4]:.4g}x the recipe's: {c3[0][8]:.4g}x the analytic" in text
    assert f"against {c3[0][9]:.4g}x (the ramp's" in text
    ramp, balanced = (h[(c, "C3", "no prior", "x1")][8] for c in ("the ramp", "balanced L1"))
    assert f"the ramp's {ramp:.1f}x and the balanced L1's {balanced:.1f}x above" in text
    others = [c3[0][5], c3[0][6], c3[0][7], *(v for r in c3[1:] for v in r[4:8])]
    assert f"Every other entry is {min(others):.4g}-{max(others):.4g}x" in text
    free3 = [r[10] for r in c3]
    assert f"free runs at 2 s {min(free3):.4g}-{max(free3):.4g}x" in text
    runs = [r for r in json.loads((RESULTS / "horizons" / "runs.json").read_text())["rows"]
            if r[0] == "L-BFGS polish" and r[1] == "C3"]  # fmt: skip
    times = [r[6] / r[7] for r in runs]
    assert f"{min(times):.1f}-{max(times):.1f}x the recipe's seconds in all" in text
    polish = [json.loads((RESULTS / "polish" / f"c3-seed{k}.json").read_text())["seconds"]
              for k in (0, 1, 2)]  # fmt: skip
    assert f"The polish took {min(polish):.0f}-{max(polish):.0f} s" in text


def test_what_the_ensemble_section_says() -> None:
    module = _script("ensemble_summary", RESULTS / "ensemble" / "summarize.py")
    stored = json.loads((RESULTS / "ensemble" / "summary.json").read_text())
    assert stored == json.loads(json.dumps(module.table()))
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    rows = {(r[0], r[1]): r for r in stored["rows"]}
    ratios = {
        s: [v for k, r in rows.items() if k[0] == s for v in r[2:6]] for s in ("C1", "C2", "C3")
    }
    assert max(max(v) for v in ratios.values()) < 1  # below the members' mean everywhere
    assert f"most on C1 ({min(ratios['C1']):.4g}-{max(ratios['C1']):.4g}x)" in text
    assert f"least on C2 ({min(ratios['C2']):.4g}-{max(ratios['C2']):.4g}x)" in text
    quoted = (rows[("C1", "x1")][6], rows[("C3", "x1")][6], rows[("C2", "x1")][6])
    said = "x1 at 0.1 s is {:.4g}x the analytic baseline on C1 (the target is 2x), {:.4g}x on C3"
    assert said.format(*quoted[:2]) + f" and {quoted[2]:.4g}x on C2" in text
    for system in ("c1", "c2", "c3"):  # the members are the recipe runs the tables compare with
        found = json.loads((RESULTS / "ensemble" / f"{system}.json").read_text())
        for k, member in enumerate(found["members"]):
            path = RESULTS / "ramp" / f"default-{system}-seed{k}.json"
            if path.is_file():  # C2 has a scored recipe run for seed 0 only
                ref = json.loads(path.read_text())["mean_abs_error"]["zoh"]
                np.testing.assert_allclose(member, ref, rtol=1e-9)


def test_what_the_c3_prior_sindyc_bullet_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    run = json.loads((RESULTS / "horizons" / "sindyc-cli" / "c3-seed0-run.json").read_text())
    start = run["summary"]["initial_validation_error"]
    assert run["summary"]["stopped"] == "diverged" and start > 1
    assert f"seed 0's data validates at {start:.0f} before training" in text
    bench = json.loads((RESULTS / "horizons" / "sindyc" / "c3-seed0-run.json").read_text())
    assert f"all the data: {bench['summary']['initial_validation_error']:,.0f})" in text
    assert f'"the given start validates at {start:.3g} before training: worse than' in text


def test_what_the_multiple_shooting_section_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    h, ms = _horizons(), "multiple shooting, S = 20"
    c3 = [h[(ms, "C3", "no prior", s)] for s in ("x1", "x2", "x3", "x4")]
    polish = h[("L-BFGS polish", "C3", "no prior", "x1")][8]
    ensemble = json.loads((RESULTS / "ensemble" / "summary.json").read_text())["rows"]
    ensemble_c3 = next(r[6] for r in ensemble if r[:2] == ["C3", "x1"])
    assert (
        f"x1 at 0.1 s is {c3[0][4]:.4g}x the recipe's error: {c3[0][8]:.4g}x the analytic "
        f"baseline, against {c3[0][9]:.4g}x (the L-BFGS polish: {polish:.4g}x; the ensemble: "
        f"{ensemble_c3:.4g}x; the target is 2x)"
    ) in text
    assert c3[0][4] < 1 and c3[0][8] > 2  # better than the recipe, and still above the target
    others = [*c3[0][5:8], *(v for r in c3[1:] for v in r[4:8])]
    assert f"The other entries are {min(others):.4g}-{max(others):.4g}x the recipe's" in text
    free = [r[10] for r in c3]
    assert f"the free runs at 2 s {min(free):.4g}-{max(free):.4g}x" in text
    c1 = [h[(ms, "C1", "no prior", s)] for s in ("x1", "x2")]
    assert min(v for r in c1 for v in r[4:8]) > 1  # "worse at every horizon"
    assert f"x1 {min(c1[0][4:8]):.4g}-{max(c1[0][4:8]):.4g}x the recipe's error" in text
    assert f"{c1[0][8]:.4g}x the analytic baseline at 0.1 s against {c1[0][9]:.4g}x" in text
    assert f"free runs gain ({c1[0][10]:.4g}x and {c1[1][10]:.4g}x at 2 s" in text
    runs = [r for r in json.loads((RESULTS / "horizons" / "runs.json").read_text())["rows"]
            if r[0] == ms]  # fmt: skip
    assert len(runs) == 6 and all(r[8] > r[9] for r in runs)  # "worse on all six runs"
    validation = [r[8] / r[9] for r in runs]
    assert f"({min(validation):.3g}-{max(validation):.3g}x the recipe's best)" in text
    times = [r[6] / r[7] for r in runs]
    assert f"The trainings took {min(times):.1f}-{max(times):.1f}x the recipe's seconds" in text
    bench = (RESULTS / "horizons" / "shooting-step-cost.txt").read_text()
    ratios = re.findall(r"with shooting = 20 [\d.]+ ms \(([\d.]+)x\)", bench)
    batches = re.findall(r"batch (\d+), m 100", bench)
    assert batches == ["256", "64"] and len(ratios) == 4  # C1-like, C3-like per batch
    assert (TUNED["c1"]["batch_size"], TUNED["c3"]["batch_size"]) == (256, 64)
    assert f"takes {ratios[0]}x the single shot's at C1's recipe batch (256" in text
    assert f"and {ratios[3]}x at C3's (64)" in text


def test_what_the_step_cost_section_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())

    def per_epoch(system: str, seed: int) -> float:
        prior, plain = (json.loads((RESULTS / "ramp" / f"{stem}-seed{seed}.json").read_text())
                        ["summary"] for stem in (system, f"default-{system}"))  # fmt: skip
        return (prior["seconds"] / prior["epochs_run"]) / (plain["seconds"] / plain["epochs_run"])

    c1, c3 = ([per_epoch(s, k) for k in (0, 1, 2)] for s in ("c1", "c3"))
    assert f"C1 {min(c1):.2f}-{max(c1):.2f}x, C2 {per_epoch('c2', 0):.2f}x (seed 0" in text
    assert f"C3 {min(c3):.2f}-{max(c3):.2f}x. C1 is at the limit, and C3 misses it" in text
    assert min(c3) > 1.5 and max(c1) > 1.5 > min(c1)
    epochs = json.loads((RESULTS / "step-cost" / "c3-epochs.json").read_text())
    before, after = epochs["prior_before"], epochs["prior_after"]
    assert len(before) == len(after) == 9
    assert [e["val_error"] for e in before] == [e["val_error"] for e in after]  # same training
    assert f"in {after[-1]['seconds']:.0f} s instead of {before[-1]['seconds']:.0f} s" in text
    for name, column in (("before.txt", 0), ("after.txt", 1)):
        bench = (RESULTS / "step-cost" / name).read_text()
        found = re.findall(r"(c\d): batch .*: ([\d.]+)x", bench)
        assert [s for s, _ in found] == ["c1", "c2", "c3"]
        for system, ratio in found:
            row = re.search(rf"\| {system.upper()} \| ([\d.]+)x \| ([\d.]+)x \|", text)
            assert row is not None and row.group(column + 1) == ratio, (name, system)
    stop = json.loads((RESULTS / "step-cost" / "c3-newton-stop.json").read_text())
    stop = stop["prior_newton_stop"]
    assert len(stop) == 9 and stop[0]["val_error"] != after[0]["val_error"]
    first, last = ([run[k]["val_error"] for run in (stop, after)] for k in (0, -1))
    said = "after the first epoch, {:.5g} against {:.5g}, and by epoch 9 the run was elsewhere"
    said += " ({:.4g} against {:.4g}"
    assert said.format(*first, *last) in text


def test_what_the_same_load_c3_prior_run_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    runs = json.loads((RESULTS / "step-cost" / "c3-full-runs.json").read_text())
    prior, plain = runs["prior"], [runs["no_prior"][f"seed{k}"] for k in (0, 1, 2)]
    assert prior["epochs_run"] == 107 and all(r["epochs_run"] == 107 for r in plain)
    assert f"ran the recipe's 107 epochs in {prior['seconds']:.0f} s" in text
    took = ", ".join(f"{r['seconds']:.0f}" for r in plain[:2]) + f" and {plain[2]['seconds']:.0f} s"
    assert f"They took {took}" in text
    ratios = [prior["seconds"] / r["seconds"] for r in plain]
    assert f"the prior costs {min(ratios):.2f}-{max(ratios):.2f}x per epoch" in text
    long = json.loads((RESULTS / "horizons" / "long-prior-c3-seed0.json").read_text())["summary"]
    assert prior["best_validation_error"] == long["best_validation_error"]  # to every digit
    assert prior["best_epoch"] == long["best_epoch"]
    said = f"best validation error is {prior['best_validation_error']:.6g} (epoch "
    assert said + f"{prior['best_epoch']})" in text
    for k, run in enumerate(plain):
        ref = json.loads((RESULTS / "ramp" / f"default-c3-seed{k}.json").read_text())["summary"]
        assert run["best_validation_error"] == ref["best_validation_error"]


def _per_seed_over_analytic(stem: str, system: str, seeds: tuple[int, ...]) -> np.ndarray:
    """Per seed, Algorithm 1's mean |error| over the analytic baseline's, (seeds, horizons,
    states), from the horizons files ``<stem>-seed<K>.json`` (their hold: zoh)."""
    analytic = json.loads((ROOT / f"docs/results/defaults/{system}-seed0.json").read_text())
    base = np.asarray(analytic["analytic"]["mean_abs_error"])
    files = [RESULTS / "horizons" / f"{stem}-seed{k}.json" for k in seeds]
    return np.array([np.asarray(json.loads(f.read_text())["mean_abs_error"]["zoh"]) / base
                     for f in files])  # fmt: skip


def test_what_the_short_runs_section_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    h = _horizons()
    x1, x2 = (h[("300 runs of 0.2 s", "C1", "no prior", s)] for s in ("x1", "x2"))
    assert f"x1 at 0.1 s is {x1[8]:.4g}x the analytic baseline over the three seeds" in text
    assert f"(the paper's data: {x1[9]:.3g}x; the target is at most 2x)" in text
    per_seed = _per_seed_over_analytic("shortruns-default-c1", "c1", (0, 1, 2))
    at_01 = ", ".join(f"{v:.4g}x" for v in per_seed[:-1, 0, 0])
    assert f"below 2x: {at_01} and {per_seed[-1, 0, 0]:.4g}x" in text
    assert per_seed[:, 0, 0].max() <= 2
    assert f"(at most {per_seed[:, 1:, :].max():.3g}x on any seed)" in text
    assert per_seed[:, 1:, :].max() < 1  # "every state at 0.5, 1 and 2 s stays below"
    assert f"x1 improves at every horizon ({min(x1[4:8]):.2g}-{max(x1[4:8]):.2g}x" in text
    assert max(x1[4:8]) < 1
    assert f"x2 at 0.1 s ({x2[4]:.2f}x); x2 loses at 0.5, 1 and 2 s ({x2[5]:.2f}x," in text
    assert f"{x2[6]:.2f}x and {x2[7]:.2f}x the recipe's)" in text
    assert x2[4] < 1 < min(x2[5:8])
    c3 = [h[("2,400 runs of 1 s", "C3", "no prior", s)] for s in ("x1", "x2", "x3", "x4")]
    assert f"x1 at 0.1 s is {c3[0][8]:.4g}x the baseline against {c3[0][9]:.4g}x" in text
    assert f"(up to {max(r[7] for r in c3):.3g}x the recipe's at 2 s)" in text
    counts = {system: json.loads((RESULTS / "horizons" / f"shortruns-default-{system}-seed0.json")
                                 .read_text())["run"] for system in ("c1", "c3")}  # fmt: skip
    assert "--trajectories 300 --duration 0.2" in counts["c1"]
    assert "--trajectories 2400 --duration 1" in counts["c3"]
    paper = C1().paper  # the recipe's data: the paper's runs at its rate
    short = round(300 * (0.2 * paper.rate + 1))
    long = round(paper.trajectories * (paper.duration * paper.rate + 1))
    assert f"as many samples ({short:,} against {long:,})" in text


def test_what_the_middle_design_bullet_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    h = _horizons()
    x1, x2 = (h[("100 runs of 0.6 s", "C1", "no prior", s)] for s in ("x1", "x2"))
    assert f"give x1 at 0.1 s {x1[8]:.4g}x the baseline over the seeds" in text
    per_seed = _per_seed_over_analytic("midruns-default-c1", "c1", (0, 1, 2))
    assert per_seed[2, 0, 0] > 2 and per_seed[:2, 0, 0].max() < 2
    assert f"but seed 2 is above the target ({per_seed[2, 0, 0]:.4g}x)" in text
    assert f"({x1[7]:.2f}x and {x2[7]:.2f}x the recipe's error)" in text
    assert min(x1[7], x2[7]) > 1
    short = h[("300 runs of 0.2 s", "C1", "no prior", "x1")]
    assert short[8] < x1[8] < x1[9]  # "the gain at 0.1 s grows with the number of starts"


def test_what_the_pinned_output_bullet_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    h = _horizons()
    c3 = [h[("phi's z1 pinned to x1", "C3", "no prior", s)] for s in ("x1", "x2", "x3", "x4")]
    c1 = [h[("phi's z1 pinned to x1", "C1", "no prior", s)] for s in ("x1", "x2")]
    assert f"x1 at 0.1 s goes from {c3[0][9]:.4g}x to {c3[0][8]:.4g}x the baseline" in text
    others = [*c3[0][5:8], *(v for r in c3[1:] for v in r[4:8])]
    assert f"but {sum(v > 1 for v in others)} of the other {len(others)} entries get worse" in text
    assert f"(up to {max(others):.3g}x the recipe's)" in text
    ratios = [v for r in c1 for v in r[4:8]]
    assert (
        min(ratios) > 1 and f"every entry gets worse ({min(ratios):.3g}-{max(ratios):.3g}x)" in text
    )


def test_the_plants_page_quotes_the_short_runs() -> None:
    plants = " ".join((ROOT / "docs" / "plants.md").read_text(encoding="utf-8").split())
    x1 = _horizons()[("300 runs of 0.2 s", "C1", "no prior", "x1")]
    assert f"from {x1[9]:.3g}x to {x1[8]:.4g}x the analytic baseline's" in plants
    heading = "## Many short runs instead of a few long ones: C1's short horizon is its data"
    assert heading in DOC.read_text(encoding="utf-8")
    assert "prior.md#many-short-runs-instead-of-a-few-long-ones-c1s-short-horizon" in plants


def test_what_the_one_step_weight_bullet_says() -> None:
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    rows = [_horizons()[("a5 = 10", "C3", "no prior", s)] for s in ("x1", "x2", "x3", "x4")]
    x1, x2 = rows[0], rows[1]
    assert f"x1 at 0.1 s falls from {x1[9]:.4g}x to {x1[8]:.4g}x the baseline" in text
    assert f"x2 at 0.1 s rises from {x2[9]:.4g}x to {x2[8]:.4g}x" in text
    later = [v for r in rows for v in r[5:8]]
    assert f"and {sum(v > 1 for v in later)} of the {len(later)} entries at 0.5-2 s" in text
    assert f"get worse (up to {max(later):.3g}x the recipe's)" in text
    assert round(x1[8] / 2) == 3  # "still 3x the target"


def test_c1_with_the_prior_on_the_new_default_data_is_as_quoted() -> None:
    """docs/prior.md, "C1's new default data, with the prior": the table is its script's
    output, and the quoted figures are its rows and per-seed files."""
    folder = RESULTS / "short_runs"
    module = _script("prior_short_runs", folder / "summarize.py")
    table = module.table()
    assert json.loads((folder / "table.json").read_text()) == json.loads(json.dumps(table))
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    rows = {(r[0], r[1]): r[2:] for r in table["rows"]}
    prior = [v[0] for v in rows.values()]
    assert max(prior) < 1  # below the analytic baseline everywhere
    analytic = np.asarray(
        json.loads((ROOT / "docs/results/defaults/c1-seed0.json").read_text())["analytic"][
            "mean_abs_error"
        ]
    )
    per_seed = max(
        float(
            np.max(
                np.asarray(
                    json.loads((folder / f"c1-seed{k}.json").read_text())["mean_abs_error"]["foh"]
                )
                / analytic
            )
        )
        for k in (0, 1, 2)
    )
    assert (
        f"at most {max(prior):.3f}x over the seeds' mean (at most {per_seed:.3f}x on one seed)"
        in text
    )
    x1, x1_long = rows[(0.1, "x1")], rows[(2.0, "x1")]
    assert f"x1 at 0.1 s is {x1[0]:.3f}x against {x1[1]:.3f}x on the paper's data" in text
    assert f"(x1 at 2 s {x1_long[0]:.3f}x against {x1_long[1]:.3f}x)" in text
    # Below the no-prior default at 0.1 and 0.5 s, above it at 1 and 2 s, on both states;
    # on the paper's data above it on x2 at 1 and 2 s and x1 at 2 s.
    for (t, state), (new, paper, default_new, default_paper) in rows.items():
        assert (new < default_new) == (t <= 0.5)
        assert (paper > default_paper) == ((t, state) in {(1.0, "x2"), (2.0, "x1"), (2.0, "x2")})


def test_c1s_prior_loops_on_the_new_default_data_meet_the_control_targets() -> None:
    """docs/prior.md, "C1's new default data, with the prior": the closed loop as quoted."""
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    benches = [
        json.loads((RESULTS / f"short_runs/control-c1-seed{k}.json").read_text()) for k in (0, 1, 2)
    ]
    ratios, offsets = {"origin": [], "equilibrium": []}, []
    for bench in benches:
        assert bench["learned_model"] == "predictor"
        for name, scenario in bench["scenarios"].items():
            assert scenario["learned"]["settled_fraction"] == 1.0, name
            if name in ratios:
                ratios[name].append(scenario["learned_vs_exact"]["settling_time_median"])
                offsets.append(scenario["learned"]["offset_max"])
    assert max(ratios["origin"]) <= 1.5 and max(offsets) <= 2e-3  # issue 21's C1 targets
    assert f"at most {max(ratios['origin']):.2f}x the exact law's median settling time at" in text
    assert f"the origin and {max(ratios['equilibrium']):.2f}x at the equilibrium" in text
    mantissa, exponent = f"{max(offsets):.1e}".split("e")
    assert f"offsets at most {mantissa}e{int(exponent)} box widths there" in text
