"""The probe: careless and hostile invocations of the CLI, each answered by one error line and
exit 2, with nothing already saved lost or changed.

In the suite every case runs in-process through ``flinn.cli.main``. Run as a script,
``python tests/test_probe.py``, each runs as a real ``flinn`` process and a table is printed
(also a file-size limit, which only a separate process can have).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import struct
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flinn.data import Dataset
from flinn.generation import simulate_dataset
from flinn.systems import C1

TINY_TOML = """
epochs = 2
steps_per_epoch = 2
batch_size = 8
window = 8
curriculum = [4]
curriculum_epochs = 1
validation_fraction = 0.25

[model]
alpha_hidden = [8]
beta_hidden = [8]
coupling_hidden = [8]
"""


@dataclass(frozen=True)
class Case:
    """One probe: the arguments, given the fixture folder; what must stay untouched."""

    name: str
    argv: Callable[[Path], list[str]]
    keep: tuple[str, ...] = ()
    mention: str = ""


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def _config(root: Path, name: str, extra: str) -> str:
    return str(
        _write(root / f"{name}.toml", TINY_TOML.replace("epochs = 2", extra + "\nepochs = 2"))
    )


def _hostile_checkpoint(root: Path) -> str:
    """The trained run's best checkpoint with a header claiming huge hidden layers."""
    raw = (root / "run" / "best.safetensors").read_bytes()
    size = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8 : 8 + size])
    meta = header["__metadata__"]
    key = next(k for k, v in meta.items() if "alpha_hidden" in v)
    meta[key] = meta[key].replace('"alpha_hidden": [8]', '"alpha_hidden": [200000, 200000]')
    body = json.dumps(header).encode()
    path = root / "hostile.safetensors"
    path.write_bytes(struct.pack("<Q", len(body)) + body + raw[8 + size :])
    return str(path)


def _npz_with(root: Path, name: str, x: np.ndarray, u: np.ndarray) -> str:
    path = root / f"{name}.npz"
    np.savez(path, x=x, u=u, dt=np.float64(1e-3))
    return str(path)


def _huge_header_npz(root: Path) -> str:
    path = root / "huge.npz"
    import zipfile

    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000, 1000000), }"
    header = header.ljust(118) + "\n"
    member = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode()
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("x.npy", member + b"\0" * 64)
        z.writestr("u.npy", member + b"\0" * 64)
    return str(path)


def _csv_extra_column(root: Path) -> str:
    text = "trajectory,t,x1,x2,u,extra\n" + "".join(
        f"0,{k * 1e-3:.3f},0.1,0.2,0.5,9\n" for k in range(20)
    )
    return str(_write(root / "extra.csv", text))


def _data(root: Path) -> str:
    return str(root / "data.npz")


def _run(root: Path, name: str = "") -> str:
    return str(root / "run" / name) if name else str(root / "run")


def _tampered(root: Path, name: str, key: str, value: float | None, rehash: bool) -> str:
    """The run's best checkpoint with tensor ``key`` set to ``value`` (None: its first entry
    nudged by 1e-3); ``rehash``: its checksums recomputed, as a forger would."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    from flinn.training.checkpoint_integrity import CHECKSUMS_KEY, tensor_checksums

    source = root / "run" / "best.safetensors"
    with safe_open(str(source), framework="pt") as fh:
        meta = dict(fh.metadata())
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    t = tensors[key].clone()
    if value is None:
        t.view(-1)[0] += 1e-3
    else:
        t.fill_(value)
    tensors[key] = t
    if rehash:
        meta[CHECKSUMS_KEY] = tensor_checksums(tensors)
    path = root / f"{name}.safetensors"
    save_file(tensors, str(path), metadata=meta)
    return str(path)


def _csv_with_value(root: Path, name: str, value: str) -> str:
    rows = "".join(f"0,{k * 1e-3:.3f},0.1,0.2,{value if k == 5 else '0.5'}\n" for k in range(20))
    return str(_write(root / f"{name}.csv", "trajectory,t,x1,x2,u\n" + rows))


def _run_with_changed_data(root: Path) -> str:
    """A copy of the run whose recorded training data changed after it trained."""
    import json as _json

    run = _copy_run(root, "init-run")
    moved = root / "moved.npz"  # stands for the run's data file, rewritten since
    simulate_dataset(C1(), trajectories=4, duration=0.1, rate=1000.0, seed=5).save(moved)
    (run / "source.json").write_text(_json.dumps({"data": str(moved)}))
    return str(run)


# Issue 25: writers, reproduce, checkpoints, memory, extreme numbers, silent input.
WRITER_CASES = [
    Case(
        "export numpy onto the best checkpoint",
        lambda r: [
            "export",
            "--model",
            _run(r),
            "--format",
            "numpy",
            "--poles",
            "-3",
            "-4",
            "--out",
            _run(r, "best.safetensors"),
        ],
        keep=("run/best.safetensors",),
        mention="overwrite",
    ),
    Case(
        "export c onto the last checkpoint",
        lambda r: [
            "export",
            "--model",
            _run(r, "last.safetensors"),
            "--format",
            "c",
            "--poles",
            "-3",
            "-4",
            "--out",
            _run(r, "last.safetensors"),
        ],
        keep=("run/last.safetensors",),
        mention="overwrite",
    ),
    Case(
        "control --json onto config.toml",
        lambda r: [
            "control",
            "--model",
            _run(r),
            "--system",
            "c1",
            "--starts",
            "1",
            "--duration",
            "0.05",
            "--no-tracking",
            "--json",
            _run(r, "config.toml"),
        ],
        keep=("run/config.toml",),
        mention="overwrite",
    ),
    Case(
        "evaluate --json onto summary.json",
        lambda r: [
            "evaluate",
            "--model",
            _run(r),
            "--data",
            _data(r),
            "--json",
            _run(r, "summary.json"),
        ],
        keep=("run/summary.json",),
        mention="overwrite",
    ),
    Case(
        "collect --out into the run's data.npz",
        lambda r: [
            "collect",
            "--model",
            str(_copy_run(r, "collect-run")),
            "--system",
            "c1",
            "--targets",
            "0",
            "--runs",
            "1",
            "--duration",
            "0.05",
            "--out",
            str(r / "collect-run" / "data.npz"),
        ],
        keep=("collect-run/source.json",),
        mention="training run",
    ),
    Case(
        "simulate --out into the run's data.npz",
        lambda r: [
            "simulate",
            "--system",
            "c1",
            "--trajectories",
            "1",
            "--duration",
            "0.05",
            "--out",
            _run(r, "data.npz"),
        ],
        keep=("run/source.json",),
        mention="training run",
    ),
    Case(
        "simulate over a user's file without --force",
        lambda r: [
            "simulate",
            "--system",
            "c1",
            "--trajectories",
            "1",
            "--duration",
            "0.05",
            "--out",
            _data(r),
        ],
        keep=("data.npz",),
        mention="--force",
    ),
    Case(
        "reproduce into a user's folder",
        lambda r: ["reproduce", "c1", "--out", str(r / "mine")],
        keep=("mine/config.toml", "mine/notes.txt"),
        mention="not empty",
    ),
    Case(
        "reproduce with a run that lacks data.npz",
        lambda r: ["reproduce", "c1", "--model", _run(r), "--out", str(r / "rep")],
        keep=("run/best.safetensors",),
        mention="data.npz",
    ),
    Case(
        "one changed weight",
        lambda r: [
            "export",
            "--model",
            _tampered(r, "nudged", "model.alpha_net.net.0.weight", None, rehash=False),
            "--format",
            "numpy",
            "--poles",
            "-3",
            "-4",
            "--out",
            str(r / "nudged.npz"),
        ],
        mention="changed",
    ),
    Case(
        "NaN beta_net weights",
        lambda r: [
            "export",
            "--model",
            _tampered(r, "nan-beta", "model.beta_net.net.0.weight", float("nan"), rehash=True),
            "--format",
            "numpy",
            "--poles",
            "-3",
            "-4",
            "--out",
            str(r / "nan-beta.npz"),
        ],
        mention="beta_net",
    ),
    Case(
        "a NaN u_max",
        lambda r: [
            "control",
            "--model",
            _tampered(r, "nan-umax", "model.u_max", float("nan"), rehash=True),
            "--system",
            "c1",
            "--starts",
            "1",
            "--duration",
            "0.05",
        ],
        mention="u_max",
    ),
    Case(
        "a layer sign of 0",
        lambda r: [
            "export",
            "--model",
            _tampered(r, "sign0", "model.inn.linear.sign", 0.0, rehash=True),
            "--format",
            "c",
            "--poles",
            "-3",
            "-4",
            "--out",
            str(r / "sign0.c"),
        ],
        mention="sign",
    ),
    Case(
        "control --starts 1e9",
        lambda r: ["control", "--model", _run(r), "--system", "c1", "--starts", "1000000000"],
        mention="memory",
    ),
    Case(
        "simulate --trajectories 1e9 with the paper's duration and rate",
        lambda r: [
            "simulate",
            "--system",
            "c1",
            "--trajectories",
            "1000000000",
            "--out",
            str(r / "billion.npz"),
        ],
        mention="memory",
    ),
    Case(
        "control --duration 1e9",
        lambda r: [
            "control",
            "--model",
            _run(r),
            "--system",
            "c1",
            "--starts",
            "1",
            "--duration",
            "1e9",
        ],
        mention="memory",
    ),
    Case(
        "collect --runs 1e9",
        lambda r: [
            "collect",
            "--model",
            _run(r),
            "--system",
            "c1",
            "--targets",
            "0",
            "--runs",
            "1000000000",
            "--out",
            str(r / "runs.npz"),
        ],
        mention="memory",
    ),
    Case(
        "collect --duration 1e9",
        lambda r: [
            "collect",
            "--model",
            _run(r),
            "--system",
            "c1",
            "--targets",
            "0",
            "--duration",
            "1e9",
            "--out",
            str(r / "long.npz"),
        ],
        mention="memory",
    ),
    Case(
        "evaluate --horizons inf",
        lambda r: ["evaluate", "--model", _run(r), "--data", _data(r), "--horizons", "inf"],
        mention="horizons",
    ),
    Case(
        "evaluate --horizons 1e308",
        lambda r: ["evaluate", "--model", _run(r), "--data", _data(r), "--horizons", "1e308"],
        mention="horizon",
    ),
    Case(
        "control --u-limit inf",
        lambda r: ["control", "--model", _run(r), "--system", "c1", "--u-limit", "inf"],
        mention="u-limit",
    ),
    Case(
        "control --u-limit 1e308",
        lambda r: ["control", "--model", _run(r), "--system", "c1", "--u-limit", "1e308"],
        mention="u-limit",
    ),
    Case(
        "simulate --process-noise 1e300",
        lambda r: [
            "simulate",
            "--system",
            "c1",
            "--trajectories",
            "1",
            "--duration",
            "0.05",
            "--process-noise",
            "1e300",
            "--out",
            str(r / "noisy.npz"),
        ],
        mention="non-finite",
    ),
    Case(
        "collect --targets 1e200",
        lambda r: [
            "collect",
            "--model",
            _run(r),
            "--system",
            "c1",
            "--targets",
            "1e200",
            "--runs",
            "1",
            "--duration",
            "0.05",
            "--out",
            str(r / "far.npz"),
        ],
        mention="equilibrium",
    ),
    Case(
        "--threads 100000",
        lambda r: ["evaluate", "--model", _run(r), "--data", _data(r), "--threads", "100000"],
        mention="threads",
    ),
    Case(
        "a CSV value 1_000",
        lambda r: ["evaluate", "--model", _run(r), "--data", _csv_with_value(r, "under", "1_000")],
        mention="1_000",
    ),
    Case(
        "a CSV value in Arabic-Indic digits",
        lambda r: [
            "evaluate",
            "--model",
            _run(r),
            "--data",
            _csv_with_value(r, "arabic", "\u0661\u0662"),
        ],
        mention="not a number",
    ),
    Case(
        "the same --data twice",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--data",
            f"{r}/./data.npz",  # another spelling of the same file
            "--out",
            str(r / "twice"),
            "--config",
            str(r / "tiny.toml"),
        ],
        mention="twice",
    ),
    Case(
        "--init of a run whose data changed",
        lambda r: [
            "train",
            "--init",
            _run_with_changed_data(r),
            "--out",
            str(r / "fine"),
            "--config",
            str(r / "tiny.toml"),
        ],
        mention="changed",
    ),
    Case(
        "--poles -1e9 is a value (one pole of two)",
        lambda r: ["control", "--model", _run(r), "--system", "c1", "--poles", "-1e9"],
        mention="got 1",
    ),
]


CASES = [
    Case(
        "out is a user's folder",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "mine"),
            "--config",
            str(r / "tiny.toml"),
        ],
        keep=("mine/config.toml", "mine/notes.txt"),
        mention="refusing",
    ),
    Case(
        "out is a file",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "afile"),
            "--config",
            str(r / "tiny.toml"),
        ],
        keep=("afile",),
    ),
    Case(
        "out under a file",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "afile" / "run"),
            "--config",
            str(r / "tiny.toml"),
        ],
        keep=("afile",),
    ),
    Case(
        "out is a finished run",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "run"),
            "--config",
            str(r / "tiny.toml"),
        ],
        keep=("run/best.safetensors", "run/metrics.jsonl"),
    ),
    Case(
        "device foo",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--device",
            "foo",
            "--out",
            str(r / "dev1"),
            "--config",
            str(r / "tiny.toml"),
        ],
        mention="device",
    ),
    Case(
        "device meta",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--device",
            "meta",
            "--out",
            str(r / "dev2"),
            "--config",
            str(r / "tiny.toml"),
        ],
        mention="device",
    ),
    Case(
        "seed of the wrong type",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "c1"),
            "--config",
            _config(r, "seed", 'seed = "seven"'),
        ],
        mention="seed",
    ),
    Case(
        "negative state weights",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "c2"),
            "--config",
            _config(r, "weights", "state_weights = [1.0, -1.0]"),
        ],
        mention="state_weights",
    ),
    Case(
        "patience 0",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "c3"),
            "--config",
            _config(r, "pat", "early_stop_patience = 0"),
        ],
        mention="patience",
    ),
    Case(
        "a string for a boolean",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "c4"),
            "--config",
            _config(r, "bool", 'normalize_loss = "true"'),
        ],
        mention="normalize_loss",
    ),
    Case(
        "floats in the curriculum",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "c5"),
            "--config",
            str(
                _write(r / "cur.toml", TINY_TOML.replace("curriculum = [4]", "curriculum = [4.5]"))
            ),
        ],
        mention="curriculum",
    ),
    Case(
        "a value beyond float32",
        lambda r: [
            "train",
            "--out",
            str(r / "d1"),
            "--data",
            _npz_with(r, "big", np.full((2, 20, 2), 1e300), np.ones((2, 20))),
        ],
    ),
    Case(
        "NaN in the data",
        lambda r: [
            "evaluate",
            "--model",
            str(r / "run"),
            "--data",
            _npz_with(r, "nan", np.full((2, 20, 2), np.nan), np.ones((2, 20))),
        ],
    ),
    Case(
        "a CSV column after u",
        lambda r: ["evaluate", "--model", str(r / "run"), "--data", _csv_extra_column(r)],
        mention="extra",
    ),
    Case(
        "an npz header claiming 1e12 numbers",
        lambda r: ["evaluate", "--model", str(r / "run"), "--data", _huge_header_npz(r)],
    ),
    Case(
        "constant input",
        lambda r: [
            "train",
            "--out",
            str(r / "d2"),
            "--config",
            str(r / "tiny.toml"),
            "--data",
            _npz_with(
                r, "const", np.random.default_rng(0).normal(size=(4, 50, 2)), np.ones((4, 50))
            ),
        ],
        mention="excite",
    ),
    Case(
        "wrong state count",
        lambda r: [
            "evaluate",
            "--model",
            str(r / "run"),
            "--data",
            _npz_with(r, "n3", np.zeros((2, 20, 3)), np.ones((2, 20))),
        ],
    ),
    Case(
        "another sampling period",
        lambda r: ["evaluate", "--model", str(r / "run"), "--data", str(r / "slow.npz")],
        mention="sampling period",
    ),
    Case(
        "a missing data file",
        lambda r: ["evaluate", "--model", str(r / "run"), "--data", str(r / "nowhere.npz")],
    ),
    Case(
        "a corrupt checkpoint",
        lambda r: [
            "evaluate",
            "--model",
            str(_write(r / "bad.safetensors", "not a checkpoint")),
            "--data",
            _data(r),
        ],
    ),
    Case(
        "a hostile checkpoint header",
        lambda r: [
            "predict",
            "--model",
            _hostile_checkpoint(r),
            "--data",
            _data(r),
            "--out",
            str(r / "p.npz"),
        ],
    ),
    Case(
        "a folder that is not a run",
        lambda r: ["evaluate", "--model", str(r / "mine"), "--data", _data(r)],
        keep=("mine/config.toml",),
    ),
    Case(
        "resume with an edited architecture",
        lambda r: ["train", "--resume", str(_edited_run(r))],
        keep=("edited/best.safetensors",),
        mention="model",
    ),
    Case(
        "resume with hostile summary JSON",
        lambda r: ["train", "--resume", str(_hostile_summary_run(r))],
        keep=("hostile-run/best.safetensors",),
    ),
    Case(
        "a learning rate of 1000",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--out",
            str(r / "lr"),
            "--config",
            _config(r, "lr", "learning_rate = 1000.0"),
        ],
    ),
    Case("unknown system", lambda r: ["simulate", "--system", "c9", "--out", str(r / "s.npz")]),
    Case(
        "simulate to a bad suffix",
        lambda r: ["simulate", "--system", "c1", "--out", str(r / "s.txt")],
    ),
    *WRITER_CASES,
]


def _copy_run(root: Path, name: str) -> Path:
    import shutil

    target = root / name
    if not target.exists():
        shutil.copytree(root / "run", target)
    return target


def _edited_run(root: Path) -> Path:
    run = _copy_run(root, "edited")
    cfg = run / "config.toml"
    cfg.write_text(cfg.read_text().replace("alpha_hidden = [8]", "alpha_hidden = [16]"))
    return run


def _hostile_summary_run(root: Path) -> Path:
    run = _copy_run(root, "hostile-run")
    (run / "summary.json").write_text('{"epochs_run": "many", "seconds": [1e999]')
    (run / "source.json").write_text("[" * 100000)
    return run


def prepare(root: Path) -> None:
    """The fixtures the cases use: data, a tiny trained run, a user's folder, a plain file."""
    from flinn import cli

    data = simulate_dataset(C1(), trajectories=4, duration=0.1, rate=1000.0, seed=0)
    data.save(root / "data.npz")
    slow = simulate_dataset(C1(), trajectories=2, duration=0.1, rate=500.0, seed=1)
    slow.save(root / "slow.npz")
    _write(root / "tiny.toml", TINY_TOML)
    _write(root / "mine" / "config.toml", "my own settings\n")
    _write(root / "mine" / "notes.txt", "my notes\n")
    _write(root / "afile", "a file\n")
    code = cli.main(
        [
            "train",
            "--data",
            str(root / "data.npz"),
            "--out",
            str(root / "run"),
            "--config",
            str(root / "tiny.toml"),
        ]
    )
    assert code == 0, "the probe's fixture run did not train"
    assert isinstance(Dataset.load(root / "data.npz"), Dataset)


_ERROR_LINE = re.compile(r"^flinn(?: [a-z]+)?: error:")


def _main_in_process(argv: list[str]) -> int:
    """``flinn.cli.main``'s exit code, argparse's exit included."""
    from flinn import cli

    try:
        return cli.main(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 1


def _digest(root: Path, names: tuple[str, ...]) -> dict[str, str]:
    return {n: hashlib.sha256((root / n).read_bytes()).hexdigest() for n in names}


def _check(case: Case, code: int, err: str, before: dict[str, str], after: dict[str, str]) -> str:
    """Empty when the case behaved, else what went wrong."""
    # flinn's own errors, and argparse's (``flinn control: error: argument ...``).
    lines = [ln for ln in err.splitlines() if _ERROR_LINE.match(ln)]
    if code != 2:
        return f"exit {code}"
    if "Traceback" in err or len(lines) != 1:
        return f"not one error line: {err[-300:]!r}"
    if case.mention and case.mention.lower() not in lines[0].lower():
        return f"the error does not mention {case.mention!r}: {lines[0]}"
    if before != after:
        return "a saved file changed"
    return ""


def test_every_probe_case_is_one_line_and_loses_nothing(tmp_path, capsys) -> None:  # noqa: ANN001
    prepare(tmp_path)
    capsys.readouterr()
    failures = []
    for case in CASES:
        argv = case.argv(tmp_path)
        before = _digest(tmp_path, case.keep)
        code = _main_in_process(argv)
        err = capsys.readouterr().err
        problem = _check(case, code, err, before, _digest(tmp_path, case.keep))
        if problem:
            failures.append(f"{case.name}: {problem}")
    assert not failures, "\n".join(failures)


def _main() -> int:
    """Every case as a separate ``flinn`` process, plus a file-size limit; prints a table."""
    flinn = [sys.executable, "-m", "flinn.cli"]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        prepare(root)
        cases = [
            *CASES,
            Case(
                "a file-size limit (RLIMIT_FSIZE 64 KiB)",
                lambda r: [
                    "simulate",
                    "--system",
                    "c1",
                    "--trajectories",
                    "50",
                    "--out",
                    str(r / "fsize.npz"),  # a name no other case uses
                ],
            ),
        ]
        bad = 0
        for case in cases:
            argv = case.argv(root)
            before = _digest(root, case.keep)
            limit = "ulimit -f 64; " if "RLIMIT" in case.name else ""
            cmd = limit + " ".join(f"'{a}'" for a in [*flinn, *argv])
            proc = subprocess.run(
                ["bash", "-c", cmd],
                capture_output=True,
                text=True,
                env={**os.environ, "PYTHONWARNINGS": "ignore"},
            )
            problem = _check(case, proc.returncode, proc.stderr, before, _digest(root, case.keep))
            last = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
            mark = "FAIL" if problem else "ok  "
            print(f"{mark} exit {proc.returncode}  {case.name:42s} {last[:90]}")
            bad += bool(problem)
        print(f"{len(cases) - bad} of {len(cases)} cases answered with one line and exit 2")
        return 1 if bad else 0


# ----- plants: --plant SPEC of flinn collect and flinn control, flinn export --dither-rms -----
# The fixture run is C1-like: 2 states, 1 input, dt = 1 ms. Each case writes its own plant file.

_PLANT = """
import numpy as np


class Plant:
    dt = 0.001
    state_box = ([-1.0] * {n}, [1.0] * {n})
    input_range = ([-1.0], [1.0])

    def reset(self, x0):
        self.x = np.array(x0, dtype=float)
        return {reset}

    def step(self, u):
        return self.x.copy()
"""


def _plant_file(root: Path, name: str, n: int = 2, reset: str = "self.x.copy()") -> str:
    return str(_write(root / f"{name}.py", _PLANT.format(n=n, reset=reset)))


def _on_plant(command: str, root: Path, spec: str) -> list[str]:
    argv = [command, "--model", str(root / "run"), "--plant", spec]
    if command == "collect":
        # -4: inside the fixture run's training box (x1 in about [-6, -2]).
        argv += ["--targets", "-4", "--runs", "1", "--duration", "0.01"]
        argv += ["--out", str(root / "plant-logs.npz")]
    return argv + (["--starts", "1", "--duration", "0.01"] if command == "control" else [])


def _export_dither(root: Path, *extra: str) -> list[str]:
    argv = ["export", "--model", str(root / "run"), "--format", "numpy", "--poles", "-3", "-4"]
    return [*argv, "--out", str(root / "dithered.npz"), *extra]


PLANT_CASES = [
    Case(
        "--plant of no known form", lambda r: _on_plant("control", r, "nonsense:x"), mention="give"
    ),
    Case(
        "--plant gymnasium env at another dt",
        lambda r: _on_plant("collect", r, "gymnasium:Pendulum-v1"),
        mention="gymnasium",
    ),
    Case(
        "--plant gymnasium env with discrete actions",
        lambda r: _on_plant("control", r, "gymnasium:CartPole-v1"),
        mention="gymnasium",
    ),
    Case(
        "--plant file that does not exist",
        lambda r: _on_plant("control", r, str(r / "absent.py") + ":Plant"),
        mention="no such file",
    ),
    Case(
        "--plant file with a syntax error",
        lambda r: _on_plant("control", r, str(_write(r / "broken.py", "def (:\n")) + ":Plant"),
        mention="SyntaxError",
    ),
    Case(
        "--plant name not in the file",
        lambda r: _on_plant("collect", r, _plant_file(r, "plant2") + ":Nope"),
        mention="defines no",
    ),
    Case(
        "--plant with 3 states for a 2-state model",
        lambda r: _on_plant("control", r, _plant_file(r, "plant3", n=3) + ":Plant"),
        mention="3",
    ),
    Case(
        "--plant whose reset returns a scalar",
        lambda r: _on_plant("collect", r, _plant_file(r, "scalar", reset="0.0") + ":Plant"),
        mention="reset returned",
    ),
    Case(
        "export --dither-rms with --what model",
        lambda r: _export_dither(r, "--what", "model", "--dither-rms", "1"),
        mention="--dither-rms",
    ),
    Case(
        "export --dither-rms with 2 values for 1 input",
        lambda r: _export_dither(r, "--dither-rms", "1", "2"),
        mention="--dither-rms",
    ),
    Case(
        "export --dither-duration not whole periods",
        lambda r: _export_dither(r, "--dither-rms", "1", "--dither-duration", "0.0015"),
        mention="whole number",
    ),
]
CASES.extend(PLANT_CASES)


# -------------------------------------------------------------------------------------------------
# Tune storage and runs stopped from outside (issue 25: defects 4, 5, 9, 10, 12).
# Kept in one block, apart from the cases above, to ease merging.
# -------------------------------------------------------------------------------------------------


def _tune_argv(root: Path, out: str, *extra: str) -> list[str]:
    return [
        "tune",
        "--data",
        _data(root),
        "--config",
        str(root / "tiny.toml"),
        "--trials",
        "1",
        "--device",
        "cpu",
        "--out",
        str(root / out),
        *extra,
    ]


def _tuned(root: Path, name: str = "tuned") -> Path:
    """A one-trial search of the probe's data (made once), or a copy of it named ``name``."""
    import shutil

    from flinn import cli

    first = root / "tuned"
    if not first.exists():
        assert cli.main(_tune_argv(root, "tuned")) == 0, "the probe's fixture search failed"
    target = root / name
    if not target.exists():
        shutil.copytree(first, target)
        # provenance.json names its journal by its absolute path: the copy's is its own.
        provenance = json.loads((target / "provenance.json").read_text())
        provenance["storage"] = f"journal file {(target / 'study.journal').resolve()}"
        (target / "provenance.json").write_text(json.dumps(provenance))
    return target


def _journal_damaged_mid_file(root: Path) -> list[str]:
    journal = _tuned(root, "damaged") / "study.journal"
    lines = journal.read_bytes().splitlines(keepends=True)
    journal.write_bytes(b"".join([lines[0], b"not a record\n", *lines[1:]]))
    return _tune_argv(root, "damaged")


def _journal_a_folder(root: Path) -> list[str]:
    (root / "nojournal" / "study.journal").mkdir(parents=True, exist_ok=True)
    return _tune_argv(root, "nojournal")


TUNE_CASES = [
    Case(
        "tune continued with other --epochs",
        lambda r: [*_tune_argv(r, _tuned(r).name), "--epochs", "5"],
        keep=("tuned/provenance.json", "tuned/best_config.toml"),
        mention="epochs = 2 there, 5 here",
    ),
    Case(
        "tune on a journal damaged mid-file",
        _journal_damaged_mid_file,
        keep=("damaged/study.journal", "damaged/provenance.json"),
        mention="damaged at line 2",
    ),
    Case(
        "tune whose default journal cannot open",
        _journal_a_folder,
        mention="study storage journal file",
    ),
]
CASES.extend(TUNE_CASES)


def _torn_journal(root: Path) -> list[str]:
    journal = _tuned(root, "torn") / "study.journal"
    journal.write_bytes(journal.read_bytes()[:-37])  # a write torn by a crash
    return _tune_argv(root, "torn")


def _killed_before_first_epoch(root: Path, name: str) -> Path:
    """A run folder as ``train`` leaves it when killed just after writing source.json."""
    run = root / name
    _write(run / "config.toml", TINY_TOML)
    _write(run / "source.json", json.dumps({"data": _data(root), "system": "c1"}))
    _write(run / ".lock", "")
    return run


#: Invocations that used to be refused or to fail, and now recover: exit 0, no traceback,
#: and ``keep`` are the files that must exist afterwards (the backup of what was repaired).
RECOVERIES = [
    Case("tune on a journal torn by a crash", _torn_journal, keep=("torn/study.journal.torn-*",)),
    Case(
        "train again after a kill before the first epoch",
        lambda r: [
            "train",
            "--data",
            _data(r),
            "--config",
            str(r / "tiny.toml"),
            "--out",
            str(_killed_before_first_epoch(r, "killed")),
        ],
        keep=("killed/last.safetensors",),
    ),
    Case(
        "resume a run killed before the first epoch",
        lambda r: ["train", "--resume", str(_killed_before_first_epoch(r, "killed2"))],
        keep=("killed2/last.safetensors",),
    ),
]


def test_every_recovery_case_exits_0_and_keeps_what_it_repaired(tmp_path, capsys) -> None:  # noqa: ANN001
    from flinn import cli

    prepare(tmp_path)
    capsys.readouterr()
    failures = []
    for case in RECOVERIES:
        code = cli.main(case.argv(tmp_path))
        err = capsys.readouterr().err
        missing = [k for k in case.keep if not list(tmp_path.glob(k))]
        if code != 0 or "Traceback" in err or missing:
            failures.append(f"{case.name}: exit {code}, missing {missing}: {err[-300:]!r}")
    assert not failures, "\n".join(failures)


if __name__ == "__main__":
    sys.exit(_main())
