"""The result tables of the README and the docs pages are rendered from committed result
files, never typed (``python docs/refresh.py`` re-renders them), and their links lead to
committed files and headings."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from flinn.evaluation.report import (
    control_seeds_table,
    control_table,
    evaluation_seeds_table,
    fmt,
    peers_table,
    results_table,
    stored_table,
    update_results_tables,
)

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULTS = ROOT / "docs" / "results.md"
NOTES = ROOT / "docs" / "closed_loop_notes.md"
#: README.md and every docs page: each table in them is checked against its file.
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]


def test_the_results_page_tables_match_their_metrics_files() -> None:
    text = RESULTS.read_text(encoding="utf-8")
    marks = re.findall(r"<!-- results: (\S+) -->", text)
    assert len(marks) >= 5, "each prediction table needs its <!-- results: PATH --> mark"
    several = re.findall(r"<!-- (?:control|evaluation)-seeds: (\S+) -->", text)
    singles = re.findall(r"<!-- (?:control|table|peers): (\S+) -->", text)
    assert len(several) >= 5 and len(singles) >= 9
    for path in marks + singles + [p for group in several for p in group.split(",")]:
        assert (ROOT / path.partition("#")[0]).is_file(), f"{path} is not committed"
    assert update_results_tables(text, ROOT) == text, "results.md differs from its files"


def test_the_readme_summary_is_rendered_from_the_result_files() -> None:
    text = README.read_text(encoding="utf-8")
    assert "<!-- summary: docs/results/summary.json -->" in text
    assert update_results_tables(text, ROOT) == text, "the README summary differs from its files"
    # The summary's rows quote the same numbers as the full tables of docs/results.md.
    c1 = json.loads((ROOT / "docs/results/c1-paper/metrics.json").read_text())
    learned = c1["long_horizon"]["learned"]["mean_abs_error"][c1["horizons"].index(1.0)]
    assert f"| C1 | prediction at 1 s, mean \\|error\\| of x1, x2 | {fmt(learned[0])}, " in text


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_marked_table_matches_its_file(page: Path) -> None:
    text = page.read_text(encoding="utf-8")
    assert update_results_tables(text, ROOT) == text, (
        f"{page.name}: a table differs from its file; run python docs/refresh.py"
    )


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_table_ends_before_the_text_after_it(page: Path) -> None:
    """Markdown reads a line of text right after a table as one more row of it (a comment
    ends the table)."""
    lines = page.read_text(encoding="utf-8").splitlines()
    for number, (row, after) in enumerate(zip(lines, lines[1:], strict=False), start=2):
        if row.startswith("|") and after and not after.startswith(("|", "<!--")):
            raise AssertionError(f"{page.name}:{number}: give the table a blank line after it")


def _anchor(heading: str) -> str:
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces to -."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_links_lead_to_committed_files_and_headings(page: Path) -> None:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue  # a web address
        path, _, anchor = target.partition("#")
        where = (page.parent / path).resolve() if path else page
        assert where.exists(), f"{page.name}: link {target} leads to no file"
        if anchor and where.suffix == ".md":
            headings = re.findall(r"^#+ (.+)$", where.read_text(encoding="utf-8"), flags=re.M)
            assert anchor in {_anchor(h) for h in headings}, f"{page.name}: no heading #{anchor}"


def test_closed_loop_notes_tables_match_their_benchmark_files() -> None:
    text = NOTES.read_text(encoding="utf-8")
    marks = re.findall(r"<!-- control: (\S+) -->", text)
    assert len(marks) >= 6
    several = re.findall(r"<!-- control-seeds: (\S+) -->", text)
    for path in marks + [p for group in several for p in group.split(",")]:
        assert (ROOT / path.partition("#")[0]).is_file(), f"{path} is not committed"
    assert update_results_tables(text, ROOT) == text, "notes tables differ from their JSON"


def test_a_mark_can_name_a_block_inside_a_file(tmp_path: Path) -> None:
    bench = {"initial_states": [[0.0]] * 2, "scenarios": {}}
    (tmp_path / "m.json").write_text(json.dumps({"control": {"control": bench}}))
    stale = "<!-- control: m.json#control.control -->\n\n| stale |\n|---|\n"
    fresh = update_results_tables(stale, tmp_path)
    assert fresh == f"<!-- control: m.json#control.control -->\n\n{control_table(bench)}\n"


def test_control_table_shows_the_stored_numbers() -> None:
    learned = {
        "settled_fraction": 0.95,
        "settling_time_median_s": 1.23456,
        "settling_time_max_s": None,
        "offset_max": 0.001,
        "ise_median": 0.5,
        "peak_u_max": 4.0,
    }
    bench = {
        "initial_states": [[0.0]] * 20,
        "scenarios": {"origin": {"learned": learned, "learned_vs_exact": {"a": 1.5}}},
    }
    rows = control_table(bench).splitlines()
    assert rows[2] == "| origin | learned | 19/20 | 1.235 / never | 0.001 | 0.5 | 4 |  |"
    assert rows[3].startswith("| origin | learned / exact | a 1.5 |")


def test_results_table_shows_the_stored_numbers(tmp_path: Path) -> None:
    metrics = {
        "state_names": ["x1"],
        "horizons": [0.5],
        "long_horizon": {
            "learned": {"mean_abs_error": [[0.123456]]},
            "analytic": {"mean_abs_error": [[7.0]]},
        },
    }
    table = results_table(metrics)
    assert table.splitlines()[2] == f"| {fmt(0.5)} | {fmt(0.123456)} | {fmt(7.0)} |"
    (tmp_path / "m.json").write_text(json.dumps(metrics))
    stale = "intro\n<!-- results: m.json -->\n\n| stale |\n|---|\n\nafter\n"
    fresh = update_results_tables(stale, tmp_path)
    assert fresh == f"intro\n<!-- results: m.json -->\n\n{table}\n\nafter\n"


def test_control_seeds_table_gives_mean_and_std() -> None:
    def bench(ratio: float, offset: float) -> dict:
        learned = {"settled_fraction": 1.0, "offset_max": offset}
        ratios = {"settling_time_median": ratio, "settling_time_max": ratio + 0.5}
        return {"scenarios": {"origin": {"learned": learned, "learned_vs_exact": ratios}}}

    rows = control_seeds_table([bench(1.0, 0.001), bench(2.0, 0.003)]).splitlines()
    assert rows[2] == "| origin | 2 | 1 +- 0 | 1.5 +- 0.5 | 2 +- 0.5 | 0.002 +- 0.001 |  |"
    # A scenario that only some benchmarks ran is left out, not a KeyError.
    extra = bench(1.0, 0.001)
    extra["scenarios"]["tracking"] = extra["scenarios"]["origin"]
    assert control_seeds_table([extra, bench(2.0, 0.003)]).splitlines() == rows


def test_evaluation_seeds_table_gives_mean_std_and_the_worst_seed() -> None:
    def run(learned: float, analytic: float) -> dict:
        return {
            "state_names": ["x1"],
            "horizons": [0.5],
            "learned": {"mean_abs_error": [[learned]]},
            "analytic": {"mean_abs_error": [[analytic]]},
        }

    rows = evaluation_seeds_table([run(1.0, 4.0), run(3.0, 4.0)]).splitlines()
    assert rows[2] == (
        f"| {fmt(0.5)} | x1 | {fmt(2.0)} +- {fmt(1.0)} | {fmt(4.0)} | "
        f"{fmt(0.5)} +- {fmt(0.25)} | {fmt(0.75)} |"
    )


def test_stored_table_formats_numbers_and_keeps_words() -> None:
    table = stored_table({"header": ["seed", "s"], "rows": [[0, 12.345678], [1, "never"]]})
    assert table.splitlines() == [
        "| seed | s |",
        "|---|---|",
        f"| 0 | {fmt(12.345678)} |",
        "| 1 | never |",
    ]


def test_peers_table_shows_each_peer_with_errors_and_marks_partial_ones() -> None:
    def errors(*values: float) -> dict:
        return {"mean_abs_error": [[v] for v in values], "trajectories": 4}

    metrics = {
        "state_names": ["x1"],
        "horizons": [0.1, 1.0],
        "long_horizon": {"learned": errors(0.5, 2.0), "analytic": errors(0.25, 8.0)},
        "peers": {
            "test_trajectories": 4,
            "models": {
                "full": {**errors(0.125, 1.0), "skipped": None},
                "partial": {**errors(3.0, 4.0), "trajectories": 2, "skipped": None},
                "gone": {"mean_abs_error": None, "trajectories": 0, "skipped": None},
                "missing": {"skipped": "needs an extra"},
            },
        },
    }
    lines = peers_table(metrics).splitlines()
    labels = ["learned", "analytic", "full", "partial*"]
    cells = ["t (s)", "state", *[f"{k} mean \\|error\\|" for k in labels]]
    assert lines[0] == "| " + " | ".join(cells) + " |"
    assert lines[2] == "| 0.1 | x1 | 0.5 | 0.25 | 0.125 | 3 |"
    assert lines[3] == "| 1 | x1 | 2 | 8 | 1 | 4 |"
    assert len(lines) == 4


def test_quoted_peer_search_times_are_their_files() -> None:
    """The results page's SINDYc search seconds for C2 and C3 are those of the committed runs."""
    text = " ".join(RESULTS.read_text().split())

    def seconds(run: str, peer: str) -> str:
        metrics = json.loads((ROOT / "docs" / "results" / run / "metrics.json").read_text())
        return f"{metrics['peers']['models'][peer]['selection_seconds']:,.0f} s"

    before, after = "c2-paper", "c2-peers-rerun"
    old = seconds(before, "sindyc"), seconds(before, "sindyc-discrete")
    assert f"(SINDYc {old[0]}, its discrete variant {old[1]})" in text
    new = seconds(after, "sindyc"), seconds(after, "sindyc-discrete")
    assert f"took {new[0]} and {new[1]}" in text
    c3 = json.loads((ROOT / "docs" / "results" / "c3-paper" / "metrics.json").read_text())
    minutes = c3["peers"]["models"]["sindyc"]["selection_seconds"] / 60
    assert f"SINDYc's search took {minutes:.1f} minutes here" in text
    assert f"peers; {c3['wall_time_s'] / 60:.0f} minutes on one core" in text
