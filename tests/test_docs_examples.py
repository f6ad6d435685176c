"""The README's tutorial and every Python example of the README and the docs pages run, on a
tiny budget, as they are written.

The tutorial is read from the README itself: its plant file (the ``python`` block that
starts with ``# my_plant.py``) is written as it stands, and each ``flinn`` command of its
``bash`` blocks is run as it stands in one folder, on logs of that plant, with only these
substitutions (tiny budgets; nothing else of a command changes):

* ``train`` gets ``--epochs 1`` (``train --resume`` keeps its run's: it takes no budget);
* ``control`` gets ``--starts 2 --duration 0.5``; ``collect`` ``--runs 2 --duration 0.5``;
* ``export --dither-rms`` gets ``--dither-runs 2 --dither-duration 0.5``;
* SINDYc's hyper-parameter search tries its first candidate only (``evaluate --baselines``);
* ``rig_log.csv``, the log of a rig that a test does not have, is the control model's first
  identification round on the plant (``runs/mine/control/round1-logs.npz``, as CSV), which
  has the same columns.

Each ``python`` block of a page runs in order in one namespace (a page's blocks build on
each other), in a copy of the tutorial's folder, with ``flinn.TrainConfig(...)`` trained for
one epoch of two steps. A block after a ``<!-- example: not run (why) -->`` line is skipped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import re
import shlex
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import flinn
from flinn.cli import main
from flinn.evaluation.peers.sindyc import SINDYc
from flinn.plants import open_loop_data, plant_from_spec

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]

#: The tiny-budget flags added to each tutorial command (see the module docstring).
TINY_FLAGS = {
    "train": ["--epochs", "1"],
    "control": ["--starts", "2", "--duration", "0.5"],
    "collect": ["--runs", "2", "--duration", "0.5"],
}
DITHER_FLAGS = ["--dither-runs", "2", "--dither-duration", "0.5"]
SKIP = "<!-- example: not run"


def tutorial_section() -> str:
    """The README's tutorial: from its heading to the next one."""
    text = README.read_text(encoding="utf-8")
    return text.split("\n## Tutorial", 1)[1].split("\n## ", 1)[0]


def tutorial_commands(section: str) -> list[list[str]]:
    """Each ``flinn`` command of the section's bash blocks, as argv without ``flinn``."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", section, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words[:1] == ["flinn"]:
                commands.append(words[1:])
    return commands


def python_blocks(text: str) -> list[str]:
    """The page's ``python`` blocks that are examples (not after a skip mark)."""
    blocks = []
    for match in re.finditer(r"```python\n(.*?)```", text, re.S):
        before = text[: match.start()].rstrip("\n").rsplit("\n", 1)[-1]
        if not before.startswith(SKIP):
            blocks.append(match.group(1))
    return blocks


def plant_source(section: str) -> str:
    """The tutorial's plant file, as the README shows it."""
    (source,) = [b for b in python_blocks(section) if b.startswith("# my_plant.py")]
    return source


def tiny(argv: list[str]) -> list[str]:
    """``argv`` with the tiny-budget flags of its command."""
    extra = [] if "--resume" in argv else list(TINY_FLAGS.get(argv[0], []))
    if argv[0] == "export" and "--dither-rms" in argv:
        extra += DITHER_FLAGS
    return argv + extra


def write_logs(folder: Path) -> None:
    """``logs.csv`` and ``test.csv``: open-loop logs of the tutorial's plant under held
    random inputs, as a user would have them (different seeds, so test is never trained on)."""
    plant = plant_from_spec(f"{folder / 'my_plant.py'}:Pendulum")
    for name, seed, runs in (("logs.csv", 0, 6), ("test.csv", 1, 3)):
        rng = np.random.default_rng(seed)
        u = np.repeat(rng.uniform(-3.0, 3.0, (runs, 21)), 10, axis=1)[:, :201]
        x0 = rng.uniform([-1.0, -2.0], [1.0, 2.0], (runs, 2))
        open_loop_data(plant, x0, u).to_csv(folder / name)


@dataclasses.dataclass
class Tutorial:
    folder: Path
    runs: list[tuple[list[str], int, str]]  # (argv as run, exit code, stdout)


@pytest.fixture(scope="module")
def tutorial(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Tutorial]:
    """The tutorial's commands run in order in one folder (see the module docstring)."""
    folder = tmp_path_factory.mktemp("tutorial")
    section = tutorial_section()
    (folder / "my_plant.py").write_text(plant_source(section), encoding="utf-8")
    write_logs(folder)
    runs = []
    with pytest.MonkeyPatch.context() as patch:
        first = SINDYc.candidates
        patch.setattr(SINDYc, "candidates", lambda self, train: first(self, train)[:1])
        patch.chdir(folder)
        for argv in tutorial_commands(section):
            if "rig_log.csv" in argv:
                flinn.Dataset.load("runs/mine/control/round1-logs.npz").to_csv("rig_log.csv")
            printed = io.StringIO()
            with contextlib.redirect_stdout(printed):
                code = main(tiny(argv))
            runs.append((tiny(argv), code, printed.getvalue()))
    yield Tutorial(folder, runs)


def test_the_tutorial_shows_every_step_of_the_path() -> None:
    steps = [argv[0] for argv in tutorial_commands(tutorial_section())]
    for step in ("train", "evaluate", "control", "export"):
        assert step in steps, f"the tutorial has no flinn {step}"
    commands = tutorial_commands(tutorial_section())
    rounds = [argv for argv in commands if argv[0] == "train" and "--plant" in argv]
    inits = [argv for argv in commands if "--init" in argv]
    assert len(rounds) == 1 and len(inits) == 1, "the rounds on the plant, the one on hardware"


def test_every_tutorial_command_runs(tutorial: Tutorial) -> None:
    for argv, code, _ in tutorial.runs:
        assert code == 0, f"flinn {shlex.join(argv)} exited {code}"


def test_the_tutorial_writes_what_it_says(tutorial: Tutorial) -> None:
    folder = tutorial.folder
    header = (folder / "logs.csv").read_text().splitlines()[0]
    assert header in tutorial_section(), "the README's CSV header is not what flinn reads"
    for path in (
        "runs/mine/best.safetensors",
        "runs/mine/source.json",
        "runs/mine/control/control.json",
        "controller.c",
        "controller.dither.csv",
        "runs/mine-r1/last.safetensors",
    ):
        assert (folder / path).is_file(), f"the tutorial did not write {path}"
    evaluated = next(out for argv, _, out in tutorial.runs if argv[0] == "evaluate")
    for peer in ("dmdc", "edmdc", "sindyc"):
        assert peer in evaluated
    controls = [out for argv, _, out in tutorial.runs if argv[0] == "control"]
    assert len(controls) == 2 and all("learned" in out and "settled" in out for out in controls)
    assert "runs on the control model of runs/mine-r1" in controls[1]  # its last checkpoint
    fine_tuned = json.loads((folder / "runs/mine-r1/source.json").read_text())
    assert fine_tuned["init_model"] == "control"
    source = (folder / "controller.c").read_text()
    assert "flinn_controller(" in source


def test_the_tutorials_first_logs_command_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The tutorial's inline ``flinn simulate --plant`` (for a user without logs), as it
    stands, on its plant file in a fresh folder: 100 runs of 2 s at the plant's period."""
    section = " ".join(tutorial_section().split())
    (command,) = re.findall(r"`flinn (simulate --plant [^`]+)`", section)
    (tmp_path / "my_plant.py").write_text(plant_source(tutorial_section()), encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    assert main(shlex.split(command)) == 0
    logs = flinn.Dataset.load(tmp_path / shlex.split(command)[-1])
    assert logs.num_trajectories == 100 and logs.dt == pytest.approx(0.01)
    assert logs.x.shape[1] == 201 and "100 open-loop runs of 2 s" in section


def _tiny_config(**options: Any) -> flinn.TrainConfig:
    """``flinn.TrainConfig(**options)`` cut to one epoch of two steps, no wall clock."""
    config = flinn.TrainConfig(**options)
    return dataclasses.replace(config, epochs=1, steps_per_epoch=2, max_minutes=None)


def run_blocks(blocks: list[str], folder: Path, patch: pytest.MonkeyPatch) -> None:
    """Run ``blocks`` in order, in one namespace, in ``folder``."""
    patch.chdir(folder)
    namespace: dict[str, Any] = {"_tiny_config": _tiny_config}
    for block in blocks:
        code = block.replace("flinn.TrainConfig(", "_tiny_config(")
        exec(compile(code, f"<{folder.name} example>", "exec"), namespace)  # noqa: S102


EXAMPLE_PAGES = [p for p in PAGES if python_blocks(p.read_text(encoding="utf-8"))]


@pytest.mark.parametrize("page", EXAMPLE_PAGES, ids=lambda p: p.name)
def test_every_python_example_runs(
    page: Path, tutorial: Tutorial, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "examples"
    shutil.copytree(tutorial.folder, folder)
    run_blocks(python_blocks(page.read_text(encoding="utf-8")), folder, monkeypatch)


def test_the_readme_and_the_python_guide_have_examples() -> None:
    names = {p.name for p in EXAMPLE_PAGES}
    assert {"README.md", "python.md"} <= names
    assert len(python_blocks(README.read_text(encoding="utf-8"))) >= 2


def test_a_skip_mark_skips_one_block() -> None:
    page = "a\n```python\nx = 1\n```\n<!-- example: not run (a rig) -->\n```python\ny = 2\n```\n"
    assert python_blocks(page) == ["x = 1\n"]
