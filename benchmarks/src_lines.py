"""Lines of ``src/flinn`` when issue 22 was filed and now, less the modules other issues added.

Run: ``python benchmarks/src_lines.py BASE [--doc docs/src_lines.md]``, from the repository
root, ``BASE`` the commit to compare with (issue 22 was filed at ``c88fdcc``: its 22,071 lines
are the issue's count). Prints the tables of docs/src_lines.md; ``--doc`` writes them into that
page between its ``<!-- src-lines -->`` marks instead.

Counts are of the ``*.py`` files below ``src/flinn``: every line (as ``wc -l``) and the
non-blank ones. The base is read from git (``git show BASE:path``), "now" from the working
tree. A feature module is a module added after ``BASE`` for another issue's feature (the
table :data:`FEATURE_MODULES` names the issue of each); issue 22's target, "at least 2,000
fewer lines", is on the rest: the code that existed at filing, in whatever modules it lives
now. Modules added after ``BASE`` for issue 22 itself (:data:`ISSUE_22_MODULES`: the split of
``cli.py`` and ``tuning.py``, the controller wrapper, the parallel reproduction) count as that
code.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

__all__ = [
    "FEATURE_MODULES",
    "ISSUE_22_MODULES",
    "base_counts",
    "feature_of",
    "line_counts",
    "render",
    "tree_counts",
]

PACKAGE = "src/flinn"

#: Modules added after the base for other issues' features, by path or folder (ending in
#: ``/``), with the issue and the feature.
FEATURE_MODULES: dict[str, str] = {
    "src/flinn/plants/": "21: plants (the plant protocol and its adapters)",
    "src/flinn/dither.py": "21: the dither schedule of the hardware round trip",
    "src/flinn/evaluation/plant_targets.py": "21: control on a plant",
    "src/flinn/evaluation/control_peers.py": "21: sindyc-fl in flinn control",
    "src/flinn/evaluation/peers/sindyc_control.py": "21: sindyc-fl in flinn control",
    "src/flinn/evaluation/peers/sindyc_prior.py": "24: the SINDYc prior (--prior sindyc)",
    "src/flinn/evaluation/control_model.py": "21: the run's control model",
    "src/flinn/cli/train_control.py": "21: flinn train's control-model stage",
    "src/flinn/training/initial_model.py": "21: --init fine-tunes the control model",
    "src/flinn/training/outputs.py": "21: inferred outputs",
    "src/flinn/feedback/mpc.py": "23: constrained MPC",
    "src/flinn/feedback/mpc_core.py": "23: constrained MPC",
    "src/flinn/feedback/qp.py": "23: constrained MPC",
    "src/flinn/export/numpy_mpc.py": "23: the MPC's numpy export",
    "src/flinn/evaluation/koopman_mpc.py": "23: Koopman MPC",
    "src/flinn/evaluation/nmpc.py": "23: the true model's nonlinear MPC",
    "src/flinn/evaluation/mpc_comparison.py": "23: flinn control --mpc",
    "src/flinn/models/prior.py": "24: the nominal-model prior",
    "src/flinn/training/prior.py": "24: the nominal-model prior",
    "src/flinn/export/plain_graph.py": "24: the prior's exports",
    "src/flinn/output_paths.py": "25: one rule for every output file",
    "src/flinn/memory_budget.py": "25: one size guard",
    "src/flinn/training/checkpoint_integrity.py": "25: checkpoint checksums",
    "src/flinn/training/tuning/journal.py": "25: the crash-safe tune journal and heartbeat",
}

#: Modules added after the base for issue 22 itself: they hold code that existed at filing
#: (or replace it), so they count with it.
ISSUE_22_MODULES: dict[str, str] = {
    "src/flinn/cli/reference.py": "item 5: the CLI reference page (docs/cli.md)",
    "src/flinn/cli/": "item 4: cli.py split into one module per command",
    "src/flinn/training/tuning/": "item 4: tuning.py split (search space, storage, provenance)",
    "src/flinn/feedback/model.py": "item 3: the controller layer wraps the model",
    "src/flinn/studies/plan.py": "item 6: the studies as a task graph",
    "src/flinn/studies/pool.py": "item 6: the studies in parallel processes",
    "src/flinn/evaluation/summary_table.py": "item 5: the README's summary table",
}

_MARK = re.compile(r"(<!-- src-lines -->\n).*?(<!-- /src-lines -->)", re.DOTALL)


def line_counts(text: str) -> tuple[int, int]:
    """``(lines, non-blank lines)`` of a file's text; ``lines`` as ``wc -l`` counts them for
    a file that ends in a newline."""
    lines = text.splitlines()
    return len(lines), sum(1 for line in lines if line.strip())


def _match(path: str, table: dict[str, str]) -> str | None:
    """The entry of ``table`` for ``path``: its own, else its folder's (the first that fits)."""
    for key, what in table.items():
        if path == key or (key.endswith("/") and path.startswith(key)):
            return what
    return None


def feature_of(path: str) -> str | None:
    """The issue and feature of a feature module (``src/flinn/...``), else None."""
    return _match(path, FEATURE_MODULES)


def tree_counts(root: Path) -> dict[str, tuple[int, int]]:
    """``{path: (lines, non-blank)}`` of every ``*.py`` below ``root/src/flinn`` on disk."""
    out = {}
    for file in sorted((root / PACKAGE).rglob("*.py")):
        if "__pycache__" not in file.parts:
            out[file.relative_to(root).as_posix()] = line_counts(file.read_text(encoding="utf-8"))
    return out


def _git(root: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(root), *args], check=True, capture_output=True, text=True
    ).stdout


def base_counts(root: Path, base: str) -> dict[str, tuple[int, int]]:
    """``{path: (lines, non-blank)}`` of every ``*.py`` below ``src/flinn`` at commit ``base``."""
    paths = _git(root, "ls-tree", "-r", "--name-only", base, "--", PACKAGE).split("\n")
    return {p: line_counts(_git(root, "show", f"{base}:{p}")) for p in paths if p.endswith(".py")}


def _sum(counts: dict[str, tuple[int, int]]) -> tuple[int, int]:
    return sum(c[0] for c in counts.values()), sum(c[1] for c in counts.values())


def _row(label: str, pair: tuple[int, int], signed: bool = False) -> str:
    f = "{:+,}" if signed else "{:,}"
    return f"| {label} | {f.format(pair[0])} | {f.format(pair[1])} |"


def render(base: str, then: dict[str, tuple[int, int]], now: dict[str, tuple[int, int]]) -> str:
    """The page's tables: the totals, the feature modules, and issue 22's own new modules."""
    features = [p for p in now if feature_of(p) is not None]
    added = [p for p in now if p not in then]
    unclassified = [
        p for p in added if feature_of(p) is None and _match(p, ISSUE_22_MODULES) is None
    ]
    if unclassified:
        raise ValueError(f"classify these new modules first: {', '.join(unclassified)}")
    old_code = {p: c for p, c in now.items() if p not in features}
    b, n, f, o = _sum(then), _sum(now), _sum({p: now[p] for p in features}), _sum(old_code)
    lines = [
        "| `src/flinn` (`*.py`) | lines | non-blank lines |",
        "| --- | ---: | ---: |",
        _row(f"at filing (`{base}`)", b),
        _row("now", n),
        _row("now, in feature modules of other issues", f),
        _row("now, without those: the code that existed at filing", o),
        _row("**change of that code since filing**", (o[0] - b[0], o[1] - b[1]), signed=True),
        "",
        "| feature module (added since filing) | issue: feature | lines | non-blank lines |",
        "| --- | --- | ---: | ---: |",
        *(f"| `{p}` | {feature_of(p)} | {now[p][0]:,} | {now[p][1]:,} |" for p in features),
        "",
        "| module added since filing for issue 22 (counted with the old code) | why | lines |",
        "| --- | --- | ---: |",
        *(
            f"| `{p}` | {_match(p, ISSUE_22_MODULES)} | {now[p][0]:,} |"
            for p in added
            if p not in features
        ),
    ]
    return "\n".join(lines + _sources(then, now, added, features)) + "\n"


def _sources(
    then: dict[str, tuple[int, int]],
    now: dict[str, tuple[int, int]],
    added: list[str],
    features: list[str],
) -> list[str]:
    """Where the old code's change comes from: the modules removed, the modules kept (the ten
    that changed most) and issue 22's new ones."""
    removed = [p for p in then if p not in now]
    kept = [p for p in then if p in now]
    change = {p: now[p][0] - then[p][0] for p in kept}
    new22 = [p for p in added if p not in features]
    rows = [
        ("modules removed since filing", -sum(then[p][0] for p in removed)),
        ("modules kept since filing, their change", sum(change.values())),
        ("modules added since filing for issue 22", sum(now[p][0] for p in new22)),
    ]
    out = [
        "",
        "| where the change of the code that existed at filing comes from | lines |",
        "| --- | ---: |",
        *(f"| {label} | {value:+,} |" for label, value in rows),
        "",
        "| removed since filing | lines then |",
        "| --- | ---: |",
        *(f"| `{p}` | {then[p][0]:,} |" for p in removed),
        "",
        "| kept since filing: the ten that changed most | lines then | lines now | change |",
        "| --- | ---: | ---: | ---: |",
    ]
    for p in sorted(kept, key=lambda p: (-abs(change[p]), p))[:10]:
        out.append(f"| `{p}` | {then[p][0]:,} | {now[p][0]:,} | {change[p]:+,} |")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("base", help="the commit to compare with (issue 22: c88fdcc)")
    parser.add_argument("--doc", help="write the tables into this page between its marks")
    args = parser.parse_args(argv)
    root = Path.cwd()
    try:
        text = render(args.base, base_counts(root, args.base), tree_counts(root))
    except ValueError as exc:
        raise SystemExit(f"src_lines: {exc}") from None
    if args.doc is None:
        sys.stdout.write(text)
        return 0
    page = Path(args.doc).read_text(encoding="utf-8")
    if not _MARK.search(page):
        raise SystemExit(f"{args.doc} has no <!-- src-lines --> ... <!-- /src-lines --> marks")
    Path(args.doc).write_text(_MARK.sub(lambda m: m.group(1) + text + m.group(2), page), "utf-8")
    print(f"wrote the tables into {args.doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
