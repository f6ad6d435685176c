"""docs/default_model.md quotes its measurements of the default model from the committed
result files: every table is rendered from them, the verdicts are the targets applied to
them, and the default the recipes ship is the one the notes choose."""

from __future__ import annotations

import importlib.util
import json
import math
import re
from pathlib import Path

import pytest

from flinn.evaluation.report import update_results_tables
from flinn.training.recipes import default_config

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "default_model"
NOTES = (ROOT / "docs" / "default_model.md").read_text(encoding="utf-8")


def _summarize():  # noqa: ANN202
    """docs/results/default_model/summarize.py as a module (the targets' one definition)."""
    spec = importlib.util.spec_from_file_location("summarize", RESULTS / "summarize.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_notes_tables_are_their_files() -> None:
    marks = re.findall(r"<!-- [a-z-]+: (\S+) -->", NOTES)
    quoted = {p.partition("#")[0] for group in marks for p in group.split(",")}
    for path in quoted:
        assert (ROOT / path).is_file(), f"{path} is not committed"
    # Every measured candidate is in the notes.
    files = _summarize().record_files(RESULTS)
    assert len(files) >= 6
    assert {str(p.relative_to(ROOT)) for p in files} <= quoted
    assert update_results_tables(NOTES, ROOT) == NOTES, "the notes' tables differ from the JSON"


def test_the_summary_is_the_targets_applied_to_every_record() -> None:
    summarize = _summarize()
    stored = json.loads((RESULTS / "summary.json").read_text(encoding="utf-8"))
    assert stored == json.loads(json.dumps(summarize.summary(summarize.record_files(RESULTS))))


def test_a_record_is_one_seed_of_one_candidate_on_the_same_test_set() -> None:
    for path in _summarize().record_files(RESULTS):
        record = json.loads(path.read_text(encoding="utf-8"))
        assert path.name == f"{record['system']}-a5-{record['a5']:g}-seed{record['seed']}.json"
        assert record["open_loop"]["learned"]["trajectories"] == 50
        assert record["open_loop"]["analytic"]["model"] == "uncertain"
        bench = record["closed_loop"]
        assert bench["system"] == record["system"] and len(bench["initial_states"]) == 20
        assert {"origin", "equilibrium"} <= set(bench["scenarios"])


def _as_good_as_exact(record: dict) -> dict:
    """``record`` with the learned loop made the exact law's and the open-loop errors half
    the analytic baseline's: a candidate that meets every target."""
    for scenario in record["closed_loop"]["scenarios"].values():
        scenario["learned"] = dict(scenario["analytic_exact"])
        scenario["learned_vs_exact"] = {"settling_time_median": 1.0, "settling_time_max": 1.0}
    ol = record["open_loop"]
    ol["learned"]["mean_abs_error"] = [
        [e / 2 for e in row] for row in ol["analytic"]["mean_abs_error"]
    ]
    return record


def test_a_verdict_fails_where_a_target_is_missed() -> None:
    summarize = _summarize()
    for path in summarize.record_files(RESULTS)[:2]:
        record = _as_good_as_exact(json.loads(path.read_text(encoding="utf-8")))
        assert summarize.verdict(record)["closed_loop_met"], path.name
        assert summarize.verdict(record)["open_loop_met"], path.name
        for key, value, field in (
            ("settled_fraction", 0.9, "learned"),
            ("settling_time_median", 1.6, "learned_vs_exact"),
            ("offset_max", 0.05, "learned"),
        ):
            bad = json.loads(json.dumps(record))
            bad["closed_loop"]["scenarios"]["origin"][field][key] = value
            assert not summarize.verdict(bad)["closed_loop_met"], (path.name, key)
        record["open_loop"]["learned"]["mean_abs_error"][1][0] = 1e9  # 0.5 s, x1
        assert not summarize.verdict(record)["open_loop_met"]


def test_the_recipes_ship_the_default_the_notes_choose() -> None:
    for name in ("c1", "c3"):
        chosen = re.search(rf"{name.upper()}'s default is `a5 = ([0-9.]+)`", NOTES)
        assert chosen is not None, f"the notes name {name}'s default"
        assert default_config(name).loss.a5 == float(chosen.group(1))


def test_the_paper_loss_records_repeat_the_committed_defaults_measurements() -> None:
    # a5 = 0 is the recipe that docs/results/defaults measured with the same commands: the
    # same training (seeded) on the same test set gives the same open-loop errors.
    for path in _summarize().record_files(RESULTS):
        record = json.loads(path.read_text(encoding="utf-8"))
        if record["a5"] != 0:
            continue
        old = ROOT / "docs/results/defaults" / f"{record['system']}-seed{record['seed']}.json"
        committed = json.loads(old.read_text(encoding="utf-8"))
        for block in ("learned", "analytic"):
            assert (
                record["open_loop"][block]["mean_abs_error"] == committed[block]["mean_abs_error"]
            ), (path.name, block)


def _records(system: str) -> list[dict]:
    files = _summarize().record_files(RESULTS)
    records = [json.loads(p.read_text(encoding="utf-8")) for p in files]
    return [r for r in records if r["system"] == system]


def test_the_quoted_misses_are_the_records() -> None:
    summarize = _summarize()
    # "every a5 > 0 loses the open-loop target, on x1 at 0.5 s only"; a5 = 0 keeps it.
    for record in _records("c1"):
        ol = record["open_loop"]
        above = [
            (h, name)
            for h in summarize.HORIZONS
            for name, le, an in zip(
                ol["state_names"],
                ol["learned"]["mean_abs_error"][ol["horizons"].index(h)],
                ol["analytic"]["mean_abs_error"][ol["horizons"].index(h)],
                strict=True,
            )
            if le >= an
        ]
        assert above == ([(0.5, "x1")] if record["a5"] > 0 else []), record["seed"]
        assert not summarize.verdict(record)["closed_loop_met"]
        if record["a5"] > 0:  # "every loop settles on seed 0, at most a tenth on seed 2"
            settled = summarize.verdict(record)["settled"]
            if record["seed"] == 0:
                assert settled == 1.0
            if record["seed"] == 2:
                assert settled <= 0.1
    # C3 at a5 = 1: "the offset on seeds 0 and 1, the median settling ratio on seed 1".
    for record in _records("c3"):
        v = summarize.verdict(record)
        assert v["open_loop_met"]
        if record["a5"] == 1:
            assert v["settled"] == 1.0
            assert (v["offset_to_limit"] > 1) == (record["seed"] in (0, 1))
            assert (v["settling_ratio"] > summarize.SETTLING_RATIO) == (record["seed"] == 1)


def test_on_c3_the_one_step_term_beats_the_papers_loss_on_every_seed() -> None:
    # "Against a5 = 0 on the same seeds it settles more loops, faster against the exact
    # law, with smaller offsets, and it keeps the open-loop target."
    summarize = _summarize()
    by = {(r["a5"], r["seed"]): summarize.verdict(r) for r in _records("c3")}
    seeds = sorted(seed for a5, seed in by if a5 == 0)
    assert seeds and all((1.0, seed) in by for seed in seeds)
    for seed in seeds:
        paper, one_step = by[(0.0, seed)], by[(1.0, seed)]
        assert one_step["settled"] >= paper["settled"], seed
        never = float("inf")  # a median that never settled
        assert one_step["settling_ratio"] < (paper["settling_ratio"] or never), seed
        assert one_step["offset"] < paper["offset"], seed
        assert one_step["open_loop_met"] and paper["open_loop_met"], seed


def test_under_the_shared_load_the_one_step_term_trained_longer() -> None:
    # "every a5 = 1 training took longer than every a5 = 0 one of the same system"
    for system in ("c1", "c3"):
        seconds = {0.0: [], 1.0: []}
        for record in _records(system):
            seconds.setdefault(record["a5"], []).append(record["training"]["seconds"])
        assert seconds[0.0] and seconds[1.0]
        assert min(seconds[1.0]) > max(seconds[0.0]), system


def _variant(name: str) -> dict:
    path = RESULTS / "control_model" / "finetune_variant" / f"{name}.json"
    return json.loads(path.read_text(encoding="utf-8"))


def test_the_control_model_summary_is_the_targets_applied_to_its_records() -> None:
    summarize = _summarize()
    files = summarize.control_model_files()
    assert {p.name for p in files} >= {"c1-seed0.json", "c1-seed1.json", "c1-seed2.json"}
    stored = json.loads((RESULTS / "control_model" / "summary.json").read_text(encoding="utf-8"))
    assert stored == json.loads(json.dumps(summarize.summary(files)))
    for path in files:
        record = json.loads(path.read_text(encoding="utf-8"))
        assert path.name == f"{record['system']}-seed{record['seed']}.json"
        assert record["a5"] == "default" and record["training"]["control_model"]["rounds"] == 2
        # The predictor is the a5 = 0 (C1) / a5 = 1 (C3) record's run: the same open loop.
        a5 = default_config(record["system"]).loss.a5
        same = RESULTS / f"{record['system']}-a5-{a5:g}-seed{record['seed']}.json"
        assert record["open_loop"] == json.loads(same.read_text(encoding="utf-8"))["open_loop"]
        assert record["closed_loop"]["learned_model"] == "control"


def test_the_dropped_variants_numbers_are_its_records() -> None:
    def origin(name: str) -> tuple[float, float | None, float]:
        scenario = _variant(name)["closed_loop"]["scenarios"]["origin"]
        ratio = scenario["learned_vs_exact"].get("settling_time_median")
        return scenario["learned"]["settled_fraction"], ratio, scenario["learned"]["offset_max"]

    assert origin("c1-seed0-round1")[1:] == (
        pytest.approx(1.21, abs=5e-3),
        pytest.approx(5.0e-4, abs=5e-6),
    )
    assert origin("c1-seed1-round1")[1:] == (
        pytest.approx(2.09, abs=5e-3),
        pytest.approx(3.9e-2, abs=5e-4),
    )
    assert origin("c1-seed1-round2")[1:] == (
        pytest.approx(1.16, abs=5e-3),
        pytest.approx(2.6e-4, abs=5e-6),
    )
    for name, offset in (("c1-seed2-round1", 0.71), ("c1-seed2-round2", 0.48)):
        settled, ratio, worst = origin(name)
        assert settled == 0 and ratio is None and worst == pytest.approx(offset, abs=5e-3)


def test_the_control_models_quoted_verdicts_are_its_records() -> None:
    summarize = _summarize()
    verdicts = {
        p.name: summarize.verdict(json.loads(p.read_text(encoding="utf-8")))
        for p in summarize.control_model_files()
    }
    for seed in (0, 1, 2):  # "C1 meets every target of the issue on every seed"
        v = verdicts[f"c1-seed{seed}.json"]
        assert v["closed_loop_met"] and v["open_loop_met"] and v["settling_ratio"] <= 1.365
        assert v["offset"] <= 7.4e-4 + 5e-6
        c3 = verdicts[f"c3-seed{seed}.json"]  # every loop settles; the offset on seed 2 only
        assert c3["settled"] == 1.0 and c3["settling_ratio"] <= 1.295
        assert (c3["offset_to_limit"] <= 1) == (seed == 2)
    assert round(verdicts["c3-seed0.json"]["offset_to_limit"], 1) == 2.2
    assert round(verdicts["c3-seed1.json"]["offset_to_limit"], 1) == 1.8
    single = summarize.verdict(json.loads((RESULTS / "c3-a5-1-seed1.json").read_text()))
    assert round(single["settling_ratio"], 2) == 1.55 and round(single["offset_to_limit"], 1) == 2.5


def test_the_init_rounds_quoted_numbers_are_its_records() -> None:
    """docs/default_model.md, "One more round by files": the ratios and offsets quoted."""
    folder = RESULTS / "control_model" / "init_round"

    def figures(name: str) -> tuple[float, float, float]:
        scenarios = json.loads((folder / name).read_text(encoding="utf-8"))["scenarios"]
        origin, eq = scenarios["origin"], scenarios["equilibrium"]
        for scenario in (origin, eq):
            assert scenario["learned"]["settled_fraction"] == 1.0
            assert scenario["learned"]["offset_max"] <= 2e-3  # the C1 target
        ratio = origin["learned_vs_exact"]["settling_time_median"]
        return (
            ratio,
            eq["learned_vs_exact"]["settling_time_median"],
            origin["learned"]["offset_max"],
        )

    before, after = figures("before.json"), figures("after.json")
    assert [round(r, 2) for r in before[:2]] == [1.35, 1.14]
    assert [round(r, 2) for r in after[:2]] == [1.38, 1.18]
    assert max(after[:2]) <= 1.5  # every C1 target kept
    assert (round(before[2], 5), round(after[2], 5)) == (7.4e-4, 4.0e-4)
    assert "1.38x the exact law's (1.35x before it), x_eq's 1.18x (1.14x)" in " ".join(
        NOTES.split()
    )


def test_the_end_to_end_run_is_the_copied_runs_record() -> None:
    """docs/default_model.md: a fresh `flinn train --system c1 --seed 0` gave the same record."""
    fresh = json.loads((RESULTS / "control_model/fresh/c1-seed0.json").read_text("utf-8"))
    copied = json.loads((RESULTS / "control_model/c1-seed0.json").read_text("utf-8"))
    assert fresh["open_loop"] == copied["open_loop"]
    assert fresh["closed_loop"]["scenarios"] == copied["closed_loop"]["scenarios"]
    assert fresh["training"]["control_model"] == copied["training"]["control_model"]
    assert round(fresh["training"]["wall_s"], -1) == 2420
    assert "2,420 s of wall time" in " ".join(NOTES.split())


def _c1_design(design: str) -> dict[str, dict]:
    """The verdicts of one C1 data design's records (docs/default_model.md, "C1's default
    data"), by seed."""
    summarize = _summarize()
    return {
        json.loads(p.read_text(encoding="utf-8"))["seed"]: summarize.verdict(
            json.loads(p.read_text(encoding="utf-8"))
        )
        for p in summarize.control_model_files(summarize.C1_DATA / design)
    }


def _x1_at_01s(design: str) -> list[float]:
    """Learned / analytic x1 error at 0.1 s of a design's predictor, per seed."""
    out = []
    for path in sorted((RESULTS / "c1_data" / design).glob("c1-seed*.json")):
        ev = json.loads(path.read_text(encoding="utf-8"))["open_loop"]
        i = ev["horizons"].index(0.1)
        out.append(ev["learned"]["mean_abs_error"][i][0] / ev["analytic"]["mean_abs_error"][i][0])
    return out


def test_the_c1_data_designs_summaries_are_their_records() -> None:
    summarize = _summarize()
    for design in summarize.C1_DESIGNS:
        folder = summarize.C1_DATA / design
        stored = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        files = summarize.control_model_files(folder)
        assert stored == json.loads(json.dumps(summarize.summary(files)))
        for path in files:
            record = json.loads(path.read_text(encoding="utf-8"))
            assert record["open_loop"]["learned"]["trajectories"] == 50
            assert record["closed_loop"]["learned_model"] == "control"
            assert len(record["closed_loop"]["initial_states"]) == 20
    assert len(summarize.control_model_files(summarize.C1_DATA / "default")) == 3


def test_c1s_default_data_meets_every_target_and_the_quoted_numbers_are_its_records() -> None:
    notes = " ".join(NOTES.split())
    default, short, mixed = (_c1_design(d) for d in ("default", "short_only", "mixed"))
    assert sorted(default) == sorted(short) == [0, 1, 2] and sorted(mixed) == [0]
    assert all(v["closed_loop_met"] and v["open_loop_met"] for v in default.values())
    worst = max(v["settling_ratio"] for v in default.values())
    assert f"at most {worst:.3f}x the exact law's median settling time" in notes
    assert max(v["offset"] for v in default.values()) <= 7.4e-4 + 5e-6
    assert f"(at most {max(v['open_loop_worst'] for v in default.values()):.3f}x)" in notes
    # The predictor is the same in the default and short_only designs: the same open loop.
    for seed in (0, 1, 2):
        same = [
            json.loads((RESULTS / "c1_data" / d / f"c1-seed{seed}.json").read_text())
            for d in ("default", "short_only")
        ]
        assert same[0]["open_loop"] == same[1]["open_loop"]
    x1 = _x1_at_01s("default")
    mean = sum(x1) / len(x1)
    assert mean <= 2.0 and max(x1) <= 2.0  # issue 24's target, every seed
    assert (
        f"x1 at 0.1 s is {mean:.3f}x the baseline over the seeds (at most {max(x1):.3f}x" in notes
    )
    # Both models on the short runs miss; the mixed set misses on its seed.
    ratios = sorted(v["settling_ratio"] for v in short.values())
    limits = sorted(v["offset_to_limit"] for v in short.values())
    assert not any(v["closed_loop_met"] for v in (*short.values(), *mixed.values()))
    assert f"{ratios[0]:.2f}-{ratios[-1]:.2f}x slower" in notes
    assert f"offsets {limits[0]:.1f}-{limits[-1]:.1f}x the limit" in notes
    assert short[2]["settled"] == 0.75
    assert (
        f"{mixed[0]['settling_ratio']:.3f}x and an offset {mixed[0]['offset_to_limit']:.2f}x"
        in notes
    )
    # The same figures where other pages quote them.
    pages = {
        name: " ".join((ROOT / name).read_text(encoding="utf-8").split())
        for name in ("README.md", "docs/results.md", "docs/plants.md", "docs/prior.md")
    }
    default_ratios = sorted(v["settling_ratio"] for v in default.values())
    assert f"within {math.ceil(worst * 100) / 100:.2f}x the exact-model law's" in pages["README.md"]
    assert (
        f"within {math.ceil(mean * 100) / 100:.2f}x of the analytic law at 0.1 s"
        in pages["README.md"]
    )
    assert (
        f"it is {mean:.3f}x the baseline's error over the seeds (at most {max(x1):.3f}x"
        in pages["docs/results.md"]
    )
    assert (
        f"{ratios[0]:.2f}-{ratios[-1]:.2f}x slower than the exact law, against "
        f"{default_ratios[0]:.2f}-{default_ratios[-1]:.2f}x" in pages["docs/plants.md"]
    )
    assert f"settled {ratios[0]:.2f}-{ratios[-1]:.2f}x slower" in pages["docs/prior.md"]


def test_c1s_default_control_model_against_the_older_records_is_as_quoted() -> None:
    notes = " ".join(NOTES.split())

    def closed(folder: str, seed: int) -> dict:
        path = RESULTS / folder / f"c1-seed{seed}.json"
        return json.loads(path.read_text(encoding="utf-8"))["closed_loop"]

    def gains(bench: dict) -> list[float]:
        return bench["designs"]["origin/learned"]["K"][0]

    new, old = closed("c1_data/default", 1), closed("control_model", 1)
    assert new["u_bounds"][1] > old["u_bounds"][1]  # the control model's range is wider
    assert f"inputs up to {new['u_bounds'][1]:.2f} against the predictor's " in notes
    assert f"{old['u_bounds'][1]:.2f} on the paper's set" in notes
    change = [
        abs(a / b - 1)
        for seed in (1, 2)
        for a, b in zip(
            gains(closed("c1_data/default", seed)),
            gains(closed("control_model", seed)),
            strict=True,
        )
    ]
    assert f"differ by up to {round(100 * max(change))} %" in notes
    same = [
        abs(a / b - 1)
        for a, b in zip(
            gains(closed("c1_data/default", 0)), gains(closed("control_model", 0)), strict=True
        )
    ]
    assert max(same) < 1e-14


def test_the_c3_control_stage_probes_are_as_quoted() -> None:
    """docs/default_model.md, "C3's offset: two control-stage settings": worst offsets to the
    limit and settling ratios over the origin and x_eq, per probe and seed."""
    notes = " ".join(NOTES.split())
    folder = RESULTS / "control_model" / "c3_probes"

    def worst(name: str) -> tuple[float, float]:
        bench = json.loads((folder / name).read_text(encoding="utf-8"))
        scenarios = [bench["scenarios"][s] for s in ("origin", "equilibrium")]
        offsets = [
            s["learned"]["offset_max"] / (2 * s["analytic_exact"]["offset_max"]) for s in scenarios
        ]
        assert all(s["learned"]["settled_fraction"] == 1.0 for s in scenarios)
        return max(offsets), max(s["learned_vs_exact"]["settling_time_median"] for s in scenarios)

    summarize = _summarize()
    for seed in (0, 1):  # today's stage repeats the records of "Two models in one run"
        record = json.loads((RESULTS / f"control_model/c3-seed{seed}.json").read_text())
        old = summarize.verdict(record)
        offset, ratio = worst(f"a5-1-seed{seed}.json")
        assert abs(offset - old["offset_to_limit"]) <= 0.01
        assert abs(ratio - old["settling_ratio"]) <= 0.002
    a1, a10, long = (
        [worst(f"{p}-seed{k}.json") for k in (0, 1)] for p in ("a5-1", "a5-10", "rounds-5s")
    )
    assert f"{a10[0][0]:.2f}x and {a10[1][0]:.2f}x the limit" in notes
    assert f"(today's stage: {a1[0][0]:.2f}x and {a1[1][0]:.2f}x)" in notes
    assert f"reaches {max(r for _, r in a10):.2f} ({max(r for _, r in a1):.2f})" in notes
    assert f"the worst offsets are {long[0][0]:.2f}x and {long[1][0]:.2f}x the limit" in notes
    assert long[0][0] < a1[0][0] and long[1][0] > a1[1][0]  # seed 0 gains a little, 1 loses
    assert all(o > 1 for o, _ in (*a10, *long))  # neither meets the target


def test_c1s_default_predictor_and_times_are_as_quoted() -> None:
    """The x2 ratios and the seconds that "C1's default data" quotes."""
    notes = " ".join(NOTES.split())

    def x2(folder: Path, files: list[str], key: str | None) -> list[float]:
        out = []
        for horizon in (0.1, 1.0, 2.0):
            ratios = []
            for name in files:
                data = json.loads((folder / name).read_text(encoding="utf-8"))
                ev = data[key] if key else data
                i = ev["horizons"].index(horizon)
                learned, analytic = ev["learned"], ev["analytic"]
                ratios.append(learned["mean_abs_error"][i][1] / analytic["mean_abs_error"][i][1])
            out.append(sum(ratios) / len(ratios))
        return out

    seeds = [f"c1-seed{k}.json" for k in (0, 1, 2)]
    new = x2(RESULTS / "c1_data" / "default", seeds, "open_loop")
    old = x2(ROOT / "docs/results/defaults", seeds, None)
    assert f"x2 at 0.1 s {new[0]:.3f}x" in notes
    assert f"({new[1]:.3f}x and {new[2]:.3g}x against {old[1]:.3g}x and {old[2]:.3g}x" in notes
    training = [
        json.loads((RESULTS / "c1_data/default" / s).read_text(encoding="utf-8"))["training"]
        for s in seeds
    ]
    fit = sorted(t["seconds"] for t in training)
    wall = sorted(t["wall_s"] for t in training)
    assert f"trained in {fit[0]:.0f}-{fit[-1]:.0f} s" in notes
    assert f"took {round(wall[0], -1):.0f}-{round(wall[-1], -1):.0f} s of wall time" in notes
