"""docs/plants.md's two-pump cascade quotes its committed files: the inferred outputs, the
rounds' targets and the closed loop, each at the quoted precision, and its commands are the
record's."""

from __future__ import annotations

import re

from plants_page import load, section

SECTION, TEXT = section("Two pumps, four tanks")


def _load(name: str) -> dict:
    return load("tank_cascade", name)


def test_each_command_of_the_section_is_in_the_record() -> None:
    recorded = _load("commands.json")["commands"]
    block = SECTION.split("```bash\n", 1)[1].split("```", 1)[0]
    for command in block.replace("\\\n", " ").splitlines():
        words = command.split()
        assert any(r.split()[: len(words)] == words for r in recorded), command


def test_the_outputs_and_the_rounds_are_the_records() -> None:
    outputs = _load("commands.json")["also"]["outputs"]
    assert outputs["states"] == ["h2", "h4"] and outputs["how"] == "inferred from the data"
    assert outputs["chains"] == [["h2", "h1"], ["h4", "h3"]]
    assert "`h2, h4 (h2 <- h1 <- u, h4 <- h3 <- u)`" in TEXT
    t = _load("control_model.json")["round_targets"]
    assert f"`h2` to {t[0]:.3g} +- {t[1] - t[0]:.3g} and +- {t[3] - t[0]:.3g} m" in TEXT


def test_the_closed_loop_is_the_file() -> None:
    result = _load("control.json")
    scenario = result["scenarios"]["equilibrium"]
    assert scenario["x_target"] == [1.0, 1.0, 0.5252, 1.5]
    # The plant's own steady state: h1 = h2, sqrt(h4) = sqrt(h3) + sqrt(h2) / 2.
    assert abs(1.5**0.5 - 0.5252**0.5 - 0.5) < 1e-4
    assert abs((1.1**0.5 / 2) ** 2 - 0.275) < 5e-4 and "`h3` = 0.275 m" in TEXT  # mid-range
    learned, peer = scenario["learned"], scenario["sindyc-fl"]
    assert learned["settled_fraction"] == peer["settled_fraction"] == 1.0
    assert f"median {learned['settling_time_median_s']:.3g} s" in TEXT
    assert f"worst {learned['settling_time_max_s']:.2g} s" in TEXT
    assert f"settles 20 of 20, median {peer['settling_time_median_s']:.3g} s" in TEXT
    (note,) = [n for n in result["notes"] if "steady state with" in n]
    h3 = re.search(r"x = \(\S+ \S+ (\S+) \S+\)", note).group(1)
    assert f"`h3` = {h3} m against the plant's 0.5252" in TEXT
