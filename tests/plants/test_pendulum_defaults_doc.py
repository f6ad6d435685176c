"""docs/plants.md's Pendulum-v1 run with defaults quotes its committed files: each number
of its prose is the file's value at the quoted precision, and each verdict follows from the
closed-loop table (its rendering is checked by tests/test_readme.py)."""

from __future__ import annotations

import re

import pytest
from plants_page import load, section

SECTION, TEXT = section("From nothing to a loop on Pendulum-v1")


def _load(name: str) -> dict:
    return load("pendulum_defaults", name)


def _rows() -> dict[tuple[float, str], dict]:
    table = _load("closed_loop.json")
    return {(r[0], r[1]): dict(zip(table["header"], r, strict=True)) for r in table["rows"]}


def test_the_run_is_quoted_from_its_summary() -> None:
    summary = _load("summary.json")
    pieces = summary["trajectories"]
    assert pieces["train"] + pieces["validation"] == 257
    assert f"257 pieces of at most 2 s ({pieces['train']} for training, " in TEXT
    assert f"{pieces['validation']} for validation" in TEXT
    assert summary["stopped"] == "early-stop" and summary["epochs_run"] == 70
    assert f"its best, {summary['best_validation_error']:.3g}, at epoch" in TEXT
    assert f"at epoch {summary['best_epoch']})" in TEXT
    assert f"{summary['seconds'] / 60:.1f} minutes for the predictor" in TEXT
    assert f"`a5 = {_load('control_model.json')['a5']}`" in TEXT


def test_each_command_of_the_section_is_in_the_record() -> None:
    recorded = _load("commands.json")["commands"]
    block = SECTION.split("```bash\n", 1)[1].split("```", 1)[0]
    for line in block.splitlines():
        command = line.split("#", 1)[0].strip()
        assert any(r.startswith(command) for r in recorded), command


def test_the_learned_law_settles_like_the_exact_law_with_integral_action() -> None:
    rows = _rows()
    for box in (0.5, 0.1):
        learned, exact = rows[(box, "learned")], rows[(box, "exact FL (integral)")]
        assert learned["settled"] == exact["settled"]
        median = learned["settling median (s)"], exact["settling median (s)"]
        assert abs(median[0] - median[1]) <= 0.1 + 1e-9
    assert rows[(0.5, "learned")]["settled"] == 0.75  # "a quarter ... do not settle"


@pytest.mark.parametrize(
    ("name", "quoted"),
    [
        ("learned", ("0.0285 rad", "0.107 rad/s")),
        ("edmdc", ("EDMDc's 0.00276", "0.0310")),
        ("sindyc", ("SINDYc's 0.00398", "0.0590")),
        ("dmdc", ("DMDc's is 0.0636", "0.786")),
    ],
)
def test_the_open_loop_errors_are_the_files(name: str, quoted: tuple[str, str]) -> None:
    evaluation = _load("evaluate.json")
    assert evaluation["horizons"] == [0.1]
    block = evaluation["learned"] if name == "learned" else evaluation[name]
    theta, rate = block["mean_abs_error"][0]
    for text, value in zip(quoted, (theta, rate), strict=True):
        assert text in TEXT
        number = re.findall(r"[0-9.]+", text)[-1]
        sig = len(number.replace(".", "").lstrip("0"))
        assert float(f"{value:.{sig}g}") == pytest.approx(float(number)), (text, value)
    assert f"On the {block['trajectories']} fresh test pieces" in TEXT
