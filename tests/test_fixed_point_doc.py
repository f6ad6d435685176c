"""docs/fixed_point.md quotes its numbers from committed files: every marked table is its
file's rendering, and those files are what benchmarks/fixed_point_table.py computes from the
runs and the gradient diagnosis beside them."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

from flinn.evaluation.report import update_results_tables

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "fixed_point.md"
RESULTS = ROOT / "docs" / "results" / "fixed_point"
TABLES = ("variants", "l1", "gradient-table", "zoh", "one-epoch")


def _table_module():  # noqa: ANN202
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return importlib.import_module("fixed_point_table")
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def test_the_doc_tables_are_their_files() -> None:
    text = DOC.read_text(encoding="utf-8")
    for stem in TABLES:
        assert f"<!-- table: docs/results/fixed_point/{stem}.json -->" in text, stem
    assert update_results_tables(text, ROOT) == text, "docs/fixed_point.md differs from its files"


def test_the_tables_are_computed_from_the_runs() -> None:
    computed = json.loads(json.dumps(_table_module().tables()))
    for stem in TABLES:
        assert json.loads((RESULTS / f"{stem}.json").read_text()) == computed[stem], stem


def test_the_drifts_are_the_runs_own() -> None:
    for row in json.loads((RESULTS / "variants.json").read_text())["rows"]:
        initial, best, last, best_drift, last_drift = row[4:9]
        assert abs(best_drift - (best / initial - 1.0)) <= 1e-12 * max(1.0, abs(best_drift))
        assert abs(last_drift - (last / initial - 1.0)) <= 1e-12 * max(1.0, abs(last_drift))


def test_the_polish_sentences_are_its_table() -> None:
    """Section 4: the drops, the means, the x1 range and the time fractions quoted."""
    table = json.loads((ROOT / "docs/results/fixed_point/polish.json").read_text())
    rows = table["rows"]
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    drops = [f"{100 * (1 - r[4] / r[1]):.1f} %" for r in rows]
    assert f"by {drops[0]}, {drops[1]} and {drops[2]}" in text
    means = [sum(r[k] for r in rows) / len(rows) for k in (1, 4)]
    assert f"(mean {means[0]:.4f} to {means[1]:.4f})" in text
    polished = [x for r in rows for x in r[10:13]]
    assert f"x1 stays {min(polished):.1f}-{max(polished):.1f}x" in text
    shares = [f"{r[6] / r[3]:.2f}x" for r in rows]
    assert f"were {shares[0]}, {shares[1]} and {shares[2]} of each" in text
    assert all(r[4] < r[1] for r in rows) and min(polished) > 1  # better, yet not the target


def _ratio(evaluation: dict, horizon: float, state: int) -> float:
    """Learned / analytic mean |error| of ``state`` at ``horizon`` (s)."""
    k = evaluation["horizons"].index(horizon)
    learned = evaluation["learned"]["mean_abs_error"][k][state]
    return learned / evaluation["analytic"]["mean_abs_error"][k][state]


def _mean(values: list[float]) -> float:
    return sum(values) / len(values)


def test_the_sindyc_start_sentences_are_its_files() -> None:
    """Section 5: the thresholds, the validation means, the times and the test ratios."""
    rows = json.loads((RESULTS / "sindyc_start.json").read_text())["rows"]
    recipe = json.loads((RESULTS / "polish.json").read_text())["rows"]
    exact = json.loads((RESULTS / "variants.json").read_text())["rows"][0][4]
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    assert [r[0] for r in rows] == [r[0] for r in recipe] == [0, 1, 2]
    assert all(r[1] == 0.01 and r[3] == "refused" and r[4] == r[5] for r in rows)
    start, trained = _mean([r[4] for r in rows]), _mean([r[6] for r in rows])
    assert f"validate at {trained:.4f} on average (the starts at {start:.4f})" in text
    assert f"{trained / exact:.2f}x the exact start's" in text and f"(2 x {exact:.5f})" in text
    mean_recipe = _mean([r[1] for r in recipe])
    assert f"the recipe's mean is {mean_recipe:.4f}" in text
    assert f"{100 * (1 - trained / mean_recipe):.0f} % below it" in text
    fits, seconds = [r[2] for r in rows], [r[3] for r in recipe]
    assert f"fits took {min(fits):.0f}-{max(fits):.0f} s" in text
    assert f"the recipe's {min(seconds):.0f}-{max(seconds):.0f} s" in text
    shares = [f"{(r[2] + r[9]) / q[3]:.2f}x" for r, q in zip(rows, recipe, strict=True)]
    assert f"took {shares[0]}, {shares[1]} and {shares[2]} the recipe's seconds" in text
    assert f"error falls {100 * (1 - trained / start):.0f} %" in text
    recipe_x1 = [x for q in recipe for x in q[7:10]]
    assert f"the recipe is {min(recipe_x1):.1f}-{max(recipe_x1):.1f}x above it" in text
    folder = RESULTS / "sindyc_start"
    evals = {
        name: [json.loads((folder / f"eval-{name}-{s}.json").read_text()) for s in (0, 1, 2)]
        for name in ("start", "sindyc")
    }
    for runs in evals.values():  # "x1 below the analytic baseline at 0.5, 1 and 2 s: met"
        assert all(_ratio(e, h, 0) < 1 for e in runs for h in (0.5, 1.0, 2.0))
        assert all(_ratio(e, 0.1, 2) > 1 for e in runs)  # x3 at 0.1 s stays above
    quoted = [
        _mean([_ratio(e, h, state) for e in evals[name]])
        for h, state in ((0.5, 2), (0.1, 0))
        for name in ("start", "sindyc")
    ]
    assert f"({quoted[0]:.3f}x to {quoted[1]:.3f}x the baseline)" in text
    assert f"({quoted[2]:.4f}x to {quoted[3]:.4f}x at 0.1 s)" in text


def test_the_sindyc_start_priors_hold_the_quoted_terms() -> None:
    """Section 5: each chosen fit is five terms, within 0.3 % of C2's coefficients."""
    import importlib.util

    c2 = {(0, 2): 0.25, (0, 20): 1.0, (1, 3): 0.25, (2, 75): -1.0, (2, 80): 1.0}
    for seed in (0, 1, 2):
        path = RESULTS / "sindyc_start" / f"prior-{seed}.py"
        spec = importlib.util.spec_from_file_location(f"prior_{seed}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        coefficients = module.COEFFICIENTS
        kept = {(int(i), int(j)) for i, j in zip(*coefficients.nonzero(), strict=True)}
        assert kept == set(c2), seed
        for (i, j), value in c2.items():
            assert abs(coefficients[i, j] / value - 1) <= 0.003, (seed, i, j)
        system = module.MODEL()
        assert system.n == 3 and system.m == 1


def test_the_c1_sindyc_start_sentences_are_its_files() -> None:
    """Section 5, C1: the starts' validation, the ratios to the baseline and to the recipe."""
    rows = json.loads((RESULTS / "sindyc_start_c1.json").read_text())["rows"]
    defaults = ROOT / "docs" / "results" / "defaults"
    recipe = json.loads((defaults / "c1-runs.json").read_text())["rows"]
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    seconds = [r[3] for r in recipe]
    assert f"took {min(seconds):.0f}-{max(seconds):.0f} s of training" in text
    chosen = [r[3 + (0, 0.01, 0.05).index(r[1])] for r in rows]
    assert f"validate at {min(chosen):.1f} to {max(chosen):.1f}, 20x and more" in text
    assert all(c >= 20 * q[6] for c, q in zip(chosen, recipe, strict=True))
    recipe_val = [q[6] for q in recipe]
    assert f"recipe's {min(recipe_val):.3f}-{max(recipe_val):.3f} for the same seeds" in text
    epochs = [r[8] for r in rows]
    assert f"after {min(epochs)}-{max(epochs)} epochs" in text
    shares = [f"{r[6] / q[6]:.2f}x" for r, q in zip(rows, recipe, strict=True)]
    assert f"{rows[0][6]:.3f}, is {float(shares[0][:-1]):.1f}x the recipe's" in text
    assert f"(seed 1: {shares[1]}, seed 2: {shares[2]})" in text
    folder = RESULTS / "sindyc_start_c1"
    start = [json.loads((folder / f"eval-start-{s}.json").read_text()) for s in (0, 1, 2)]
    trained = [json.loads((folder / f"eval-sindyc-{s}.json").read_text()) for s in (0, 1, 2)]
    base = [json.loads((defaults / f"c1-seed{s}.json").read_text()) for s in (0, 1, 2)]
    horizons = (0.1, 0.5, 1.0, 2.0)
    first = [_ratio(e, h, i) for e in start for h in horizons for i in (0, 1)]
    assert f"{min(first):.1f}-{max(first):.1f}x the analytic baseline on the test set" in text
    x1 = [_ratio(e, 0.1, 0) for e in trained]
    assert f"x1 at 0.1 s is {min(x1):.2f}-{max(x1):.2f}x the analytic baseline" in text
    old = [_ratio(e, 0.1, 0) for e in base]
    assert f"recipe, docs/results.md: {min(old):.2f}-{max(old):.2f}x)" in text
    assert all(_ratio(e, h, i) < 1 for e in trained for h in horizons for i in (0, 1))
    for h in (0.1, 0.5, 1.0):  # "x1's error is lower at 0.1, 0.5 and 1 s on every seed"
        assert all(_ratio(t, h, 0) < _ratio(b, h, 0) for t, b in zip(trained, base, strict=True))
    mixed = [_ratio(t, 2.0, 0) < _ratio(b, 2.0, 0) for t, b in zip(trained, base, strict=True)]
    assert any(mixed) and not all(mixed)  # "at 2 s ... mixed"
    mixed = [_ratio(t, 0.1, 1) < _ratio(b, 0.1, 1) for t, b in zip(trained, base, strict=True)]
    assert any(mixed) and not all(mixed)  # "and on x2"


def test_the_c3_sindyc_start_record_has_no_usable_start() -> None:
    """Section 5, C3: every threshold's start diverged, as the notes say."""
    record = json.loads((RESULTS / "sindyc_start_c3" / "fit-0.json").read_text())
    assert set(record["starts"]) == {"0", "0.01", "0.05"} and "chosen" not in record
    text = " ".join(DOC.read_text(encoding="utf-8").split())
    for entry in record["starts"].values():
        assert "validation_error" not in entry
        assert entry["refused"].startswith("training diverged: the validation error is not finite")
        assert "at epoch 0" in entry["refused"]
    assert '("training diverged: the validation error is not finite at epoch 0")' in text
