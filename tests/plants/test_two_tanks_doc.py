"""docs/plants.md's two-tanks section quotes its committed files: each number of its prose is
the file's value at the quoted precision, its commands are the record's, and the output line
it quotes is the one flinn prints for that chain (the table's rendering is checked by
tests/test_readme.py)."""

from __future__ import annotations

from plants_page import load, section

from flinn.training.outputs import OutputChoice

SECTION, TEXT = section("A process plant: two tanks")


def _load(name: str) -> dict:
    return load("two_tanks", name)


def _rows(name: str) -> dict[tuple[str, str], dict]:
    table = _load(name)
    return {(r[0], r[1]): dict(zip(table["header"], r, strict=True)) for r in table["rows"]}


def test_each_command_of_the_section_is_in_the_record() -> None:
    recorded = _load("commands.json")["commands"]
    blocks = [b.split("```", 1)[0] for b in SECTION.split("```bash\n")[1:]]
    for block in blocks:
        for command in block.replace("\\\n", " ").splitlines():
            words = command.split()
            assert any(r.split()[: len(words)] == words for r in recorded), command
    assert len(blocks) == 2


def test_the_rounds_targets_before_and_after() -> None:
    old = _load("control_model_old_rounds.json")["round_targets"]
    assert old[0] == 0.0 and f"`h1` at 0 and {old[1]:.3g} m" in TEXT
    new = _load("control_model.json")["round_targets"]
    assert f"`h2` = {new[0]:.3g} +- {new[1] - new[0]:.3g} and +- {new[3] - new[0]:.3g} m" in TEXT
    before = _load("control_summary_old_rounds.json")["best_validation_error"]
    after = _load("control_summary_first_state.json")["best_validation_error"]
    assert f"from {before:.3g} to {after:.3g}" in TEXT and after < before
    worst = [
        _rows(name)[("-2, -2.5", "learned (integrates h1, the run's output)")]["settling max (s)"]
        for name in ("closed_loop_old_rounds.json", "closed_loop_first_state.json")
    ]
    assert f"default poles from {worst[0]:g} s to {worst[1]:g} s" in TEXT


def test_the_quoted_output_line_is_flinns() -> None:
    line = OutputChoice((1,), "inferred from the data", ((1, 0),)).describe(("h1", "h2"))
    assert line.startswith("integrated outputs: h2 (inferred from the data: h2 <- h1 <- u)")
    assert "`integrated outputs: h2 (inferred from the data: h2 <- h1 <- u)`" in TEXT
    assert _load("summary.json")["state_names"] == ["h1", "h2"]


def test_the_closed_loop_ratios_are_the_table() -> None:
    rows = _rows("closed_loop.json")
    own, first = "learned (integrates h2, the run's output)", "learned (integrates h1)"
    quoted = {own: ("0.80x", "0.85x"), first: ("1.6x", "1.9x")}
    for law, texts in quoted.items():
        for poles, text in zip(("-1, -1.5", "-2, -2.5"), texts, strict=True):
            exact = rows[(poles, "exact FL (integrates h2)")]["settling median (s)"]
            ratio = rows[(poles, law)]["settling median (s)"] / exact
            digits = len(text.split(".")[1]) - 1
            assert f"{ratio:.{digits}f}x" == text and text in TEXT
    assert all(r["settled"] == 1.0 for r in rows.values())
    learned = _load("control.json")["scenarios"]["equilibrium"]["learned"]
    assert learned["settled_fraction"] == 1.0 and "settles 20 of 20" in TEXT
    assert f"median {learned['settling_time_median_s']:.3g} s" in TEXT
    assert f"worst {learned['settling_time_max_s']:.3g} s" in TEXT
    peer = _load("control.json")["scenarios"]["equilibrium"]["sindyc-fl"]
    assert peer["settled_fraction"] == 1.0
    median = f"{peer['settling_time_median_s']:.2g}"
    assert f"`sindyc-fl` law on the same output settles 20 of 20, median {median} s" in TEXT


def test_the_open_loop_errors_are_the_files() -> None:
    evaluation = _load("evaluate.json")
    assert evaluation["horizons"] == [0.1, 0.5, 1.0, 2.0]
    first, last = (evaluation["learned"]["mean_abs_error"][k] for k in (0, 3))
    assert (
        f"at 0.1 s the predictor's mean absolute error is {first[0]:.3g} m and {first[1]:.3g} m"
        in TEXT
    )  # noqa: E501
    edmdc = evaluation["edmdc"]["mean_abs_error"]
    assert f"EDMDc's {edmdc[0][0]:.3g} and {edmdc[0][1]:.3g}" in TEXT
    dmdc = evaluation["dmdc"]["mean_abs_error"][0]
    assert f"DMDc's {dmdc[0]:.3g} and {dmdc[1]:.3g}" in TEXT
    assert f"At 2 s it is {last[0]:.3g} and {last[1]:.3g}" in TEXT
    assert f"EDMDc's is {edmdc[3][0]:.3g} and {edmdc[3][1]:.3g}" in TEXT
    assert edmdc[0][0] < first[0] and edmdc[3][1] < last[1]  # "the weak part"


def test_the_mpc_paragraph_is_its_file() -> None:
    result = _load("mpc_h1_limit_1p65.json")
    assert result["command"] in _load("commands.json")["commands"]
    mpc, linear, koopman = (result[k] for k in ("mpc", "linear", "koopman"))
    assert "nmpc" not in result
    u_eq = float(result["notes"][0].rsplit("u_eq = ", 1)[1])
    assert f"`(1.5, 1.5)`, {u_eq:.3g}" in TEXT and abs(u_eq - 0.8 * 1.5**0.5) < 0.01
    assert f"The learned MPC costs {mpc['cost_mean']:.3g}" in TEXT
    assert f"at most {mpc['x_violation_pct_max']['0']:.2g} % of its width" in TEXT
    assert f"on {mpc['x_at_limit_starts']['0']} of the 20 starts" in TEXT
    assert f"linear law costs {linear['cost_mean']:.3g}" in TEXT
    assert f"overshoots it by {linear['x_violation_pct_max']['0']:.2g} %" in TEXT
    assert f"Koopman MPC on EDMDc costs {koopman['cost_mean']:.3g}" in TEXT
    assert f"overshoots by {koopman['x_violation_pct_max']['0']:.2g} %" in TEXT
    assert all(r["settled"] == 20 and r["u_violation_max"] == 0.0 for r in (mpc, linear, koopman))
