"""flinn reproduce end to end on a tiny budget: every study returns well-formed results, the
report shows exactly the numbers of metrics.json, and worker processes give the report of one."""

from __future__ import annotations

import dataclasses
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from flinn.errors import StudyError
from flinn.evaluation.peers import peer_names
from flinn.evaluation.report import fmt
from flinn.reproduce import Budget, reproduce

TINY = Budget(
    "tiny",
    {"c1": 0.04},
    0.02,
    "TINY test budget",
    test_trajectories=3,
    train_trajectories=4,
    duration=0.3,
    control_minutes=0.02,
    round_minutes=0.02,
    round_runs=5,
    round_duration=0.3,
    control_starts=2,
    control_duration=0.3,
)
#: TINY with one epoch for every training (the minutes only a guard): a seeded reproduction,
#: the same numbers whichever process runs a study.
ONE_EPOCH = dataclasses.replace(
    TINY,
    main_minutes={"c1": 5.0},
    study_minutes=5.0,
    control_minutes=5.0,
    round_minutes=5.0,
    main_epochs={"c1": 1},
    study_epochs=1,
    control_epochs=1,
    round_epochs=1,
)


def _reproduce(budget: Budget, out: Path, jobs: int, **options: object) -> Path:
    with warnings.catch_warnings():
        # Four 0.3 s trajectories cover a small box: the controller rightly warns that the
        # origin lies outside it, and that such a short training may learn nothing.
        warnings.filterwarnings("ignore", message=r"x_eq = .* outside", category=UserWarning)
        warnings.filterwarnings("ignore", message=r"the validation error never fell")
        return reproduce("c1", budget, out, jobs=jobs, **options)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The studies in two worker processes."""
    return _reproduce(ONE_EPOCH, tmp_path_factory.mktemp("report"), 2, log=lambda _: None)


def _numbers(obj: object) -> list[float]:
    if isinstance(obj, bool) or obj is None:
        return []
    if isinstance(obj, (int, float)):
        return [float(obj)]
    if isinstance(obj, dict):
        return [v for value in obj.values() for v in _numbers(value)]
    if isinstance(obj, list):
        return [v for value in obj for v in _numbers(value)]
    return []


def test_every_study_is_well_formed(report: Path) -> None:
    m = json.loads((report / "metrics.json").read_text())
    h, n = len(m["horizons"]), len(m["state_names"])
    assert m["horizons"] == [0.1]  # the only default horizon within 0.3 s
    tables = [
        m["long_horizon"]["learned"],
        m["long_horizon"]["analytic"],
        m["noise"]["measurement"]["learned"],
        m["noise"]["process"]["analytic"],
        m["l4"]["with"],
        m["l4"]["without"],
        m["two_stage"]["joint"],
        m["two_stage"]["two_stage"],
    ]
    for table in tables:
        mean = np.array(table["mean_abs_error"])
        assert mean.shape == (h, n) and np.all(np.isfinite(mean)) and np.all(mean >= 0)
    assert len(m["training"]["eigenvalues_A"]) == n
    assert len(m["l4"]["eigenvalues_A_with"]) == n
    cl = m["closed_loop"]
    assert len(cl["convergence_time_v0_s"]) == len(cl["initial_states"]) == 6
    for key in ("paper_loss", "control"):
        bench = m["control"][key]
        assert len(bench["initial_states"]) == 2
        assert set(bench["scenarios"]) == {"origin", "equilibrium", "tracking"}
        for scenario in bench["scenarios"].values():
            assert 0 <= scenario["learned"]["settled_fraction"] <= 1
    training = m["control"]["control"]["training"]
    assert training["a5"] == 1.0 and training["round_start_fraction"] == 0.5  # C1's setting
    assert list(m["peers"]["models"]) == peer_names()
    for name, peer in m["peers"]["models"].items():
        if peer["skipped"] is not None:
            assert isinstance(peer["skipped"], str) and peer["skipped"], name
            continue
        mean = np.array(peer["mean_abs_error"])
        assert mean.shape == (h, n) and np.all(np.isfinite(mean)) and np.all(mean >= 0), name
        assert 0 <= peer["blown_up_fraction"] < 1 and peer["fit_seconds"] >= 0, name
    for key, png in m["figures"].items():
        assert (report / png).stat().st_size > 10_000, key
    # every method's error curve in one figure, shown in the peers section
    assert "peers" in m["figures"]
    assert f"![peers]({m['figures']['peers']})" in (report / "report.md").read_text()
    assert m["training"]["initial_validation_error"] > 0


def test_report_lists_exactly_the_numbers_of_metrics_json(report: Path) -> None:
    m = json.loads((report / "metrics.json").read_text())
    text = (report / "report.md").read_text()
    assert "TINY test budget" in text
    # every entry of every error table is in the report, formatted by fmt
    for section in (m["long_horizon"], m["noise"]["measurement"], m["noise"]["process"]):
        for method in ("learned", "analytic"):
            for row in section[method]["mean_abs_error"]:
                for value in row:
                    assert f"| {fmt(value)} |" in text
    # the peers' errors too, and the line that says where one beats the learned model
    learned = m["long_horizon"]["learned"]["mean_abs_error"]
    wins = []
    for name, peer in m["peers"]["models"].items():
        if peer.get("mean_abs_error") is None:
            continue
        for row in peer["mean_abs_error"]:
            for value in row:
                assert f"| {fmt(value)} |" in text
        cells = [
            f"{state} at {fmt(t)} s"
            for h_i, t in enumerate(m["horizons"])
            for s_i, state in enumerate(m["state_names"])
            if peer["mean_abs_error"][h_i][s_i] < learned[h_i][s_i]
        ]
        everywhere = len(cells) == len(learned) * len(learned[0])
        where = "at every horizon and state" if everywhere else f"on {', '.join(cells)}"
        wins += [f"{name} {where}"] if cells else []
    if wins:
        assert "Where a peer beats the learned model" in text
        assert all(win in text for win in wins)
    else:
        assert "No peer beats the learned model at any horizon and state." in text
    # and every number in the report's tables comes from metrics.json
    known = {fmt(v) for v in _numbers(m)}
    table_cells = [
        c.strip()
        for line in text.splitlines()
        if line.startswith("| ")
        for c in line.strip("|").split("|")
    ]
    for cell in table_cells:
        for token in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", cell):
            if (
                cell.startswith(("x", "t (s)"))
                or "/" in cell
                or token in {"1", "2", "3", "4", "5", "6"}
            ):
                continue  # state names, headers, paths, row numbers
            assert token in known or fmt(float(token)) in known, (cell, token)
    html = (report / "report.html").read_text()
    assert html.count("<img") == len(m["figures"])


def test_a_multi_input_system_reproduces_its_long_horizon_and_control_studies(
    tmp_path: Path,
) -> None:
    tiny = Budget(
        "tiny",
        {"mixed-chains": 0.04},
        0.02,
        "TINY multi-input budget",
        test_trajectories=3,
        train_trajectories=6,
        duration=0.3,
        control_minutes=0.02,
        round_minutes=0.02,
        round_runs=5,
        round_duration=0.3,
        control_starts=2,
        control_duration=0.3,
    )
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"x_eq = .* outside", category=UserWarning)
        warnings.filterwarnings("ignore", message=r"the validation error never fell")
        out = reproduce("mixed", tiny, tmp_path / "mixed", studies=("control",), log=lambda _: None)
    m = json.loads((out / "metrics.json").read_text())
    assert m["state_names"] == ["x1", "x2", "x3"]
    for method in ("learned", "analytic"):  # the analytic baseline of the wrong model, m = 2
        mean = np.array(m["long_horizon"][method]["mean_abs_error"])
        assert mean.shape == (1, 3) and np.all(np.isfinite(mean))
    assert m["control"]["outputs"] == ["x1", "x3"]  # MixedChains.output_states
    assert m["control"]["control"]["training"]["round_runs"] == 5
    for key in ("paper_loss", "control"):
        for scenario in m["control"][key]["scenarios"].values():
            assert 0 <= scenario["learned"]["settled_fraction"] <= 1
    text = (out / "report.md").read_text()
    assert "integral action on x1, x3 for the learned one" in text
    assert "dither at x1 = 0, 1, -1, 2, -2" in text
    for key, png in m["figures"].items():
        assert (out / png).stat().st_size > 10_000, key


def _timeless(obj: object, folder: Path) -> object:
    """metrics.json less what differs from run to run: seconds, the jobs and the folder."""
    if isinstance(obj, dict):
        return {
            k: _timeless(v, folder)
            for k, v in obj.items()
            if "seconds" not in k and k not in {"wall_time_s", "jobs"}
        }
    if isinstance(obj, list):
        return [_timeless(v, folder) for v in obj]
    return obj.replace(str(folder), "<out>") if isinstance(obj, str) else obj


def test_worker_processes_give_the_report_of_one_process(report: Path, tmp_path: Path) -> None:
    said: list[str] = []
    alone = _reproduce(ONE_EPOCH, tmp_path / "one", 1, log=said.append)
    both, one = (json.loads((f / "metrics.json").read_text()) for f in (report, alone))
    assert (both["jobs"], one["jobs"]) == (2, 1)
    assert _timeless(both, report) == _timeless(one, alone)  # every number, seeded
    assert list(both["figures"]) == list(one["figures"])  # the figures, in the same order
    for folder in (report, alone):
        assert sorted(p.name for p in (folder / "runs").iterdir()) == [
            "control",
            "control-round1",
            "joint",
            "l4-with",
            "main",
            "noise-measurement",
            "noise-process",
            "two-stage",
        ]
    lines = [
        [
            line
            for line in (f / "report.md").read_text().splitlines()
            if line.startswith(("#", "!["))
        ]
        for f in (report, alone)
    ]
    assert lines[0] == lines[1] and len(lines[0]) > 10
    # One line as each study starts and as it ends, with its seconds; then the total.
    started = [line for line in said if line.endswith(": started")]
    ended = [line for line in said if re.search(r": done in \d+\.\d s$", line)]
    assert len(started) == len(ended) >= 12 and "[c1] noise: started" in started
    assert re.search(r"report written to .* \(\d+\.\d min, \d+ s, 1 job\(s\)\)$", said[-1])


def test_a_study_that_fails_in_a_worker_is_one_line_and_keeps_the_others(tmp_path: Path) -> None:
    broken = dataclasses.replace(ONE_EPOCH, study_epochs=0)  # the noise study's trainings fail
    said: list[str] = []
    out = tmp_path / "report"
    with pytest.raises(StudyError) as info:
        _reproduce(broken, out, 2, log=said.append, studies=("noise", "closed-loop"))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("1 of 6 reproduction steps failed (noise); first: noise: ")
    assert "config epochs must be a positive integer, got 0" in message
    assert any(line.startswith("[c1] noise: FAILED after ") for line in said)
    # The other studies' results are in the report.
    m = json.loads((out / "metrics.json").read_text())
    assert "noise" not in m and {"long_horizon", "closed_loop"} <= set(m)
    assert set(m["figures"]) == {"training_data", "long_horizon", "single_step", "closed_loop"}
    text = (out / "report.md").read_text()
    assert "Noise study" not in text and f"![closed_loop]({m['figures']['closed_loop']})" in text


def test_jobs_must_be_a_positive_integer(tmp_path: Path) -> None:
    from flinn.cli import main
    from flinn.errors import ArgumentError

    with pytest.raises(ArgumentError, match="jobs must be a positive integer"):
        reproduce("c1", TINY, tmp_path / "report", jobs=0, log=lambda _: None)
    with pytest.raises(SystemExit):
        main(["reproduce", "c1", "--jobs", "0", "--out", str(tmp_path / "report")])
    assert not (tmp_path / "report").exists()


def test_refused_arguments_leave_no_report_folder(tmp_path: Path) -> None:
    from flinn.cli import main

    for extra in (["--model", str(tmp_path / "nowhere")], ["--device", "bogus"]):
        out = tmp_path / "report"
        assert main(["reproduce", "c1", "--out", str(out), *extra]) == 2
        assert not out.exists()


def test_a_users_folder_is_refused_before_any_work(tmp_path: Path) -> None:
    from flinn.errors import FlinnError

    mine = tmp_path / "figures-of-mine"
    (mine / "figures").mkdir(parents=True)
    (mine / "figures" / "long_horizon.png").write_bytes(b"my figure")
    with pytest.raises(FlinnError, match="not empty and not a flinn report"):
        reproduce("c1", TINY, mine, log=lambda _: None)
    assert (mine / "figures" / "long_horizon.png").read_bytes() == b"my figure"
    assert sorted(p.name for p in mine.iterdir()) == ["figures"]


def test_an_earlier_report_with_its_runs_is_refused(report: Path) -> None:
    from flinn.errors import FlinnError

    before = (report / "metrics.json").read_bytes()
    with pytest.raises(FlinnError, match="holds an earlier report with its training runs"):
        reproduce("c1", TINY, report, log=lambda _: None)
    assert (report / "metrics.json").read_bytes() == before


def test_two_reproductions_never_share_a_folder(tmp_path: Path) -> None:
    from flinn.errors import RunLockedError

    folder = tmp_path / "shared"
    folder.mkdir()
    said: list[str] = []
    # Another process's lock: a child holds it (a flock is per open file, not per process).
    import multiprocessing as mp

    ready, done = mp.Event(), mp.Event()
    child = mp.get_context("fork").Process(target=_hold, args=(folder, ready, done))
    child.start()
    try:
        assert ready.wait(30)
        with pytest.raises(RunLockedError, match="in use by another flinn reproduce"):
            reproduce("c1", TINY, folder, log=said.append)
    finally:
        done.set()
        child.join(30)
    assert said == []  # nothing was started


def _hold(folder: Path, ready, done) -> None:  # noqa: ANN001
    from flinn.training.lock import hold_run_lock

    with hold_run_lock(folder):
        ready.set()
        done.wait(60)


def test_a_reused_run_without_its_data_is_refused_before_any_work(tmp_path: Path) -> None:
    from flinn.errors import FlinnError
    from flinn.generation import simulate_dataset
    from flinn.systems import C1
    from flinn.training import TrainConfig, train

    tiny = TrainConfig(epochs=1, steps_per_epoch=1, batch_size=4, window=4, curriculum=())
    data = simulate_dataset(C1(), trajectories=3, duration=0.05, rate=1000.0, seed=0)
    run = tmp_path / "run"
    train(data, tiny, run, device="cpu", progress=False, log=lambda _: None)
    said: list[str] = []
    out = tmp_path / "report"
    with pytest.raises(FlinnError, match="L4, two-stage, control, peers studies need .* data.npz"):
        reproduce("c1", TINY, out, model_run=run, log=said.append)
    assert said == [] and not out.exists()
    # Only the studies asked for are named.
    with pytest.raises(FlinnError, match="the control study needs"):
        reproduce("c1", TINY, out, model_run=run, studies=("noise", "control"), log=said.append)
