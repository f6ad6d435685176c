"""docs/blackbox.md quotes the black-box benchmark (benchmarks/blackbox_plant.py) from its
committed result files: every settled fraction, settling time, ratio and offset in its
tables is the file's value at the quoted precision, and each verdict on issue 21's target
(>= 95 % settled, median settling <= 1.5x the model-based law's) follows from its file."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
NOTES = (DOCS / "blackbox.md").read_text(encoding="utf-8")
LAWS = {
    "learned": "learned",
    "computed torque": "computed_torque",
    "linear at target": "linear_at_target",
}
RATIOS = {"learned": "settling_median_ratio", "linear_at_target": "linear_settling_median_ratio"}
ROUNDS = {"logs": "round0", "+ collect": "round1"}
FILES = ["reacher.json", "gravity_arm.json", "gravity_arm_default.json", "gravity_arm_tiny.json"]


def _section(name: str) -> str:
    """The notes from the link to ``name`` to the next result file's link."""
    start = NOTES.index(f"(results/blackbox/{name})")
    rest = NOTES[start + 1 :]
    end = rest.find("(results/blackbox/")
    return rest if end < 0 else rest[:end]


def _rows(section: str) -> list[list[str]]:
    """The rows of the first table in ``section``."""
    rows = []
    for line in section.splitlines()[1:]:
        if line.startswith("|"):
            rows.append([cell.strip() for cell in line.strip("|").split("|")])
        elif rows:
            break
    return rows[2:]  # header and rule


def _close(quoted: str, value: float | None) -> bool:
    """``quoted`` is ``value`` written to the digits it shows ("never" for None: a loop
    that never settled)."""
    quoted = quoted.strip()
    if value is None:
        return quoted == "never"
    digits = len(quoted.split(".")[1]) if "." in quoted else 0
    return abs(float(quoted) - value) <= 0.5 * 10.0**-digits + 1e-12


def _result(name: str) -> dict:
    return json.loads((DOCS / "results" / "blackbox" / name).read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", FILES)
def test_the_table_is_the_file(name: str) -> None:
    result = _result(name)
    rows = _rows(_section(name))
    expected = {
        (r, sc, law) for r, key in ROUNDS.items() for sc in result["rounds"][key] for law in LAWS
    }
    assert {(row[0], row[1], row[2]) for row in rows} == expected
    for row in rows:
        entry = result["rounds"][ROUNDS[row[0]]][row[1]]
        metrics = entry[LAWS[row[2]]]
        assert row[3] == f"{metrics['settled_fraction']:.0%}", row
        assert _close(row[4], metrics["settling_time_median_s"]), row
        assert _close(row[5], metrics["settling_time_max_s"]), row
        law = LAWS[row[2]]
        if law == "computed_torque":
            assert row[6] == "1", row
        else:
            assert _close(row[6], entry[RATIOS[law]]), row
        assert row[7] == f"{metrics['offset_max']:.1e}", row  # box widths, 2 digits
        if law != "linear_at_target":  # the reference; the learned law's own integrator
            assert row[8] == "-", row
        else:  # the distance from the computed-torque loops: median / max over the starts
            median, largest = row[8].split(" / ")
            assert _close(median, metrics["deviation"]["median"]), row
            assert _close(largest, metrics["deviation"]["max"]), row


@pytest.mark.parametrize("name", FILES)
def test_the_verdict_on_the_target_follows_from_the_file(name: str) -> None:
    final = _result(name)["rounds"]["round1"].values()
    met = all(
        e["learned"]["settled_fraction"] >= 0.95
        and e["settling_median_ratio"] is not None
        and e["settling_median_ratio"] <= 1.5
        for e in final
    )
    section = _section(name)
    assert ("**meets** the target" in section) == met
    assert ("**misses** the target" in section) == (not met)


def test_the_training_paragraph_is_the_file() -> None:
    """The arm's first model (the epochs, validation error and |v| quoted) and its fine-tune."""
    runs = _result("gravity_arm.json")["training"]
    section = _section("gravity_arm.json")
    first = re.search(r"after (\d+) epochs with a validation error of\s+(\d+\.\d+)", section)
    assert first is not None
    assert int(first.group(1)) == runs["run0"]["epochs"]
    assert _close(first.group(2), runs["run0"]["best_validation_error"])
    sizes = re.findall(r"\|v\| = (\d+)|brought \|v\| to (\d+)", section)
    quoted = [int(a or b) for a, b in sizes]
    assert quoted == [
        round(runs["run0"]["max_abs_v_last_epoch"]),
        round(runs["run1"]["max_abs_v_last_epoch"]),
    ]
    tuned = re.search(
        r"a fine-tuning of\s+(\d+) epochs.*?validation error to (\d+\.\d+)", section, re.S
    )
    assert tuned is not None
    assert int(tuned.group(1)) == runs["run1"]["epochs"]
    assert _close(tuned.group(2), runs["run1"]["best_validation_error"])


def test_the_default_paragraph_is_the_file() -> None:
    """The defaults' run: no budget, the recipe's epochs, and the quoted errors and |v|."""
    result = _result("gravity_arm_default.json")
    runs, section = result["training"], _section("gravity_arm_default.json")
    assert result["max_minutes"] is None
    assert runs["run0"]["epochs"] == runs["run1"]["epochs"] == 100
    assert all(run["stopped"] == "epochs" for run in runs.values())
    quoted = re.search(r"the first training took ([\d,]+) s,\s+the fine-tuning ([\d,]+) s", section)
    for group, run in zip(quoted.groups(), ("run0", "run1"), strict=True):
        assert int(group.replace(",", "")) == round(runs[run]["training_s"])
    quoted = re.search(r"validated at (\d\.\d+) after its 100 epochs", section)
    assert _close(quoted.group(1), runs["run0"]["best_validation_error"])
    budgeted = _result("gravity_arm.json")["training"]["run0"]["best_validation_error"]
    assert round(budgeted / runs["run0"]["best_validation_error"]) == 8  # "8x below"
    quoted = re.search(r"\|v\| at most (\d+) on its last epoch", section)
    assert int(quoted.group(1)) == round(runs["run0"]["max_abs_v_last_epoch"] + 0.5)
    quoted = re.search(r"fine-tuning took it to\s+(\d\.\d+)", section)
    assert _close(quoted.group(1), runs["run1"]["best_validation_error"])
    for scenario in ("origin", "equilibrium"):  # "already from the logs alone"
        first = result["rounds"]["round0"][scenario]
        assert first["learned"]["settled_fraction"] == 1.0
        assert first["settling_median_ratio"] <= 1.0


@pytest.mark.parametrize(
    ("spec", "quoted"),
    [("gymnasium:Reacher-v5", "changes by 0.1 %"), ("gravity_arm", "changes by 3x")],
)
def test_the_quoted_inertia_changes_are_mujocos(spec: str, quoted: str) -> None:
    """The shoulder's inertia ``M11`` over the elbow's range, from MuJoCo's own model."""
    mujoco = pytest.importorskip("mujoco")
    pytest.importorskip("gymnasium")
    from flinn.plants import plant_from_spec

    if spec == "gravity_arm":
        spec = f"{DOCS.parent / 'benchmarks' / 'gravity_arm.py'}:GravityArm"
    loop = plant_from_spec(spec, dt=0.02).plant.loops[0]
    model = loop.model if hasattr(loop, "model") else loop.env.model
    data = mujoco.MjData(model)
    inertia = []
    for q2 in np.linspace(*model.jnt_range[1], 61):
        data.qpos[:] = 0.0
        data.qpos[1] = q2
        mujoco.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        try:
            mujoco.mj_fullM(model, data, full)
        except TypeError:  # MuJoCo before 4 takes the sparse qM
            mujoco.mj_fullM(model, full, data.qM)
        inertia.append(full[0, 0])
    assert quoted in NOTES
    change = max(inertia) / min(inertia)
    if "%" in quoted:
        assert _close("0.1", 100 * (change - 1))  # percent, to the digit quoted
    else:
        assert round(change) == 3
        assert _close("0.67", max(inertia)) and _close("0.22", min(inertia))
