"""The package's layers point down: every flinn import, even one inside a function, goes to a
lower layer. Models, data and systems never import training, evaluation, the controller or the
CLI; nothing imports the CLI or the front door."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "flinn"

#: Lowest first. A module may import only from layers strictly below its own.
LAYERS = [
    {"errors", "_version"},
    {"atomic", "runtime", "brunovsky", "output_paths", "memory_budget"},
    {"systems", "signals", "dataset_files"},
    {"simulate", "data"},
    {"dither"},  # above simulate: it checks periods with simulate.sampling_periods
    {"plants"},  # wraps the simulators (and gymnasium) for the closed-loop runners
    {"generation"},
    {"models", "analytic"},
    {"losses"},
    # Above models: the controller wraps the model. Below training: what training builds and
    # loads is the model with its controller (feedback.ControllableFLNet).
    {"feedback"},
    {"training"},
    {"evaluation", "export"},
    {"studies"},
    {"reproduce"},
    {"api"},
    {"cli"},
    {"__init__", "__main__"},
]
RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _unit(path: Path) -> str:
    """The top-level unit of a file: ``models`` for models/flnet.py, ``data`` for data.py."""
    rel = path.relative_to(PACKAGE)
    return "__init__" if rel == Path("__init__.py") else rel.parts[0].removesuffix(".py")


def _imports(source: str, package: list[str]) -> set[str]:
    """The flinn units a file imports, relative or absolute, at any depth of the file.

    ``package``: the package the file is in, below flinn (``["models"]`` for models/flnet.py).
    """
    found = set()
    for node in ast.walk(ast.parse(source)):
        names: list[list[str]] = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                module = base + (node.module.split(".") if node.module else [])
                names = [module] if module else [[alias.name] for alias in node.names]
            elif node.module and node.module.split(".")[0] == "flinn":
                names = [node.module.split(".")[1:]]
        elif isinstance(node, ast.Import):
            names = [a.name.split(".")[1:] for a in node.names if a.name.split(".")[0] == "flinn"]
        for parts in names:
            found.add(parts[0] if parts else "__init__")
    return found


def test_every_unit_has_a_layer() -> None:
    units = {_unit(p) for p in PACKAGE.rglob("*.py")}
    assert units <= set(RANK), f"place these in LAYERS: {sorted(units - set(RANK))}"


def test_imports_point_down() -> None:
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        unit = _unit(path)
        package = list(path.relative_to(PACKAGE).parts[:-1])
        for target in _imports(path.read_text(encoding="utf-8"), package) - {unit}:
            if RANK[target] >= RANK[unit]:
                wrong.append(f"{path.relative_to(PACKAGE)} imports {target}")
    assert not wrong, "imports that point up or sideways:\n" + "\n".join(wrong)


def test_the_checker_sees_function_level_imports() -> None:
    # The rule must catch the lazy import that models/flnet.py once used for the controller.
    source = "def controller():\n    from ..feedback import LinearizingController\n"
    assert _imports(source, ["models"]) == {"feedback"}
    assert _imports("import flinn.cli\nfrom flinn import api\n", []) == {"cli", "__init__"}
    assert RANK["feedback"] > RANK["models"]
