"""Data-parallel training under torchrun (gloo, 2 CPU processes): the 2-process run is the
single-process run, rank 0 alone writes, an error on rank 0 stops every rank, and a run
interrupted under torchrun resumes under torchrun."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist

import flinn.training.distributed as distributed
from flinn.cli import main
from flinn.data import Dataset
from flinn.errors import ConfigError
from flinn.generation import simulate_dataset
from flinn.models import ModelConfig
from flinn.systems import C1
from flinn.training import TrainConfig, load_checkpoint, save_config, train
from flinn.training.windows import WindowSampler

# float64, so that the 2-process and 1-process numbers can be compared to ~1e-12.
SMALL = ModelConfig(
    alpha_hidden=(16, 16), beta_hidden=(16, 16), coupling_hidden=(16, 16), dtype="float64"
)
EPOCHS = 4
TORCHRUN_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")

needs_gloo = pytest.mark.skipif(
    not (dist.is_available() and dist.is_gloo_available()),
    reason="this torch has no gloo backend: distributed training cannot be tested on the CPU",
)


def _tiny() -> TrainConfig:
    return TrainConfig(
        epochs=EPOCHS,
        steps_per_epoch=3,
        batch_size=16,
        window=8,
        curriculum=(4,),
        curriculum_epochs=1,
        model=SMALL,
        validation_fraction=0.25,
    )


@pytest.fixture(scope="module")
def c1_data() -> Dataset:
    return simulate_dataset(C1(), trajectories=8, duration=0.2, rate=200.0, seed=0)


@pytest.fixture
def no_torchrun(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in TORCHRUN_ENV:
        monkeypatch.delenv(name, raising=False)


# -- without processes -------------------------------------------------------------------------


def test_without_torchrun_there_is_no_group(no_torchrun: None) -> None:
    assert distributed.launched() is None and not distributed.is_follower()
    with distributed.session("cpu") as group:
        assert group is None
    assert not dist.is_initialized()


def test_torchrun_environment_is_read_and_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.delenv("LOCAL_RANK", raising=False)
    assert distributed.launched() == (1, 2, 1) and distributed.is_follower()
    monkeypatch.setenv("LOCAL_RANK", "0")
    assert distributed.launched() == (1, 2, 0)
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ConfigError, match="RANK must be in"):
        distributed.launched()
    monkeypatch.setenv("RANK", "one")
    with pytest.raises(ConfigError, match="not a valid rank"):
        distributed.launched()


def test_shards_split_the_batch_and_draw_like_the_whole(c1_data: Dataset) -> None:
    for size, world in ((16, 2), (17, 3), (5, 4)):
        parts = [distributed.Group(r, world, torch.device("cpu")).shard(size) for r in range(world)]
        assert parts[0][0] == 0 and parts[-1][1] == size
        assert all(a[1] == b[0] for a, b in zip(parts[:-1], parts[1:], strict=True))
        assert max(hi - lo for lo, hi in parts) - min(hi - lo for lo, hi in parts) <= 1
    sampler = WindowSampler(c1_data, dtype=torch.float64)
    whole = sampler.sample(16, 8, np.random.default_rng(3))
    halves = [sampler.sample(16, 8, np.random.default_rng(3), part) for part in ((0, 8), (8, 16))]
    for k in range(2):  # states, inputs
        assert torch.equal(torch.cat([h[k] for h in halves]), whole[k])
    # Every part advances the generator as the whole batch does (ranks stay in step).
    rng_whole, rng_part = np.random.default_rng(3), np.random.default_rng(3)
    sampler.sample(16, 8, rng_whole)
    sampler.sample(16, 8, rng_part, (8, 16))
    assert rng_whole.bit_generator.state == rng_part.bit_generator.state


@needs_gloo
def test_a_group_of_one_trains_bit_for_bit_like_no_group(
    c1_data: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_torchrun: None
) -> None:
    # Every collective of the distributed path, in this process: a group of one must change
    # no number (only the wall-clock seconds differ).
    plain = train(c1_data, _tiny(), tmp_path / "plain", progress=False, log=lambda _: None)
    for name, value in (("RANK", "0"), ("WORLD_SIZE", "1"), ("LOCAL_RANK", "0")):
        monkeypatch.setenv(name, value)
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    monkeypatch.setenv("MASTER_PORT", str(_free_port()))
    try:
        grouped = train(c1_data, _tiny(), tmp_path / "group", progress=False, log=lambda _: None)
    finally:
        distributed._leave()
    for a, b in zip(plain.history, grouped.history, strict=True):
        assert {k: v for k, v in a.items() if k != "seconds"} == {
            k: v for k, v in b.items() if k != "seconds"
        }
    for key, value in plain.model.state_dict().items():
        assert torch.equal(value, grouped.model.state_dict()[key]), key
    assert json.loads((tmp_path / "group" / "summary.json").read_text())["processes"] == 1


# -- two processes under torchrun --------------------------------------------------------------

# Runs under torchrun on every rank: three trainings through the command line, recording
# what the test checks (first gradients, every write into the run folders, exit codes).
_WORKER = r"""
import json, os, signal, sys
import numpy as np
import torch
import flinn.training.distributed as distributed
import flinn.training.trainer as trainer
from flinn.cli import main

out, data, config = sys.argv[1:4]
rank = int(os.environ["RANK"])
runs = os.path.realpath(os.path.join(out, "runs"))
record = {"writes": [], "codes": [], "digests": []}

WRITING = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC

def audit(event, args):
    # Every write, rename, removal or new folder under runs/, by this process.
    if event == "open":
        path, mode, flags = args
        writes = (isinstance(mode, str) and any(c in mode for c in "wax+")) or (
            isinstance(flags, int) and flags & WRITING
        )
        paths = [path] if writes else []
    elif event == "os.rename":  # also os.replace: the atomic writes' last act
        paths = [args[0], args[1]]
    elif event in ("os.remove", "os.mkdir", "os.rmdir"):
        paths = [args[0]]
    else:
        return
    for p in paths:
        if isinstance(p, (str, bytes, os.PathLike)):
            p = os.path.realpath(os.fsdecode(p))
            if p == runs or p.startswith(runs + os.sep):
                record["writes"].append(event + " " + os.path.relpath(p, runs))

sys.addaudithook(audit)

clip = torch.nn.utils.clip_grad_norm_
average = distributed.Group.average
train_epoch = trainer._train_epoch
finish = trainer._finish

def first_gradient(params, *args, **kwargs):
    # The gradient the optimizer is about to clip (after the all-reduce), at the first step.
    name = os.path.join(out, f"averaged{rank}.npy")
    if not os.path.exists(name):
        np.save(name, torch.cat([p.grad.reshape(-1) for p in params]).numpy())
    return clip(params, *args, **kwargs)

def local_gradient(self, params, terms, share):
    # This rank's own gradient of its half of the batch, before the all-reduce.
    name = os.path.join(out, f"local{rank}.npy")
    if not os.path.exists(name):
        np.save(name, torch.cat([p.grad.reshape(-1) for p in params]).numpy())
    return average(self, params, terms, share)

torch.nn.utils.clip_grad_norm_ = first_gradient
distributed.Group.average = local_gradient

stop_at = {"epoch": None}

def interrupted(state, *args, **kwargs):
    # A real Ctrl-C on rank 1 alone as epoch 2 begins: both ranks must stop there together.
    if state.epoch == stop_at["epoch"] and rank == 1:
        signal.raise_signal(signal.SIGINT)
    return train_epoch(state, *args, **kwargs)

def finished(state, *args, **kwargs):
    # The last state of a run (weights, Adam, RNG), to check that the ranks agree.
    record["digests"].append(trainer._state_digest(state))
    return finish(state, *args, **kwargs)

trainer._train_epoch = interrupted

trainer._finish = finished
common = ["--device", "cpu", "--threads", "1"]
# 1. rank 0 refuses a folder that is not empty: every rank stops with its error.
start = ["train", "--data", data, "--config", config, *common, "--out"]
record["codes"].append(main([*start, os.path.join(runs, "full")]))
# 2. a run interrupted after two epochs ...
stop_at["epoch"] = 2
run = os.path.join(runs, "ddp")
record["codes"].append(main([*start, run]))
with open(os.path.join(run, "summary.json")) as fh:
    record["interrupted"] = json.load(fh)["stopped"]
with open(os.path.join(run, "metrics.jsonl")) as fh:
    record["rows_saved"] = len(fh.readlines())
# 3. ... and resumed: every rank loads the last checkpoint.
stop_at["epoch"] = None
record["codes"].append(main(["train", "--resume", run, *common]))
with open(os.path.join(out, f"rank{rank}.json"), "w") as fh:
    json.dump(record, fh)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def two_processes(tmp_path_factory: pytest.TempPathFactory, c1_data: Dataset) -> dict:
    """The torchrun session of :data:`_WORKER` with 2 gloo processes, and its records."""
    if not (dist.is_available() and dist.is_gloo_available()):
        pytest.skip("this torch has no gloo backend: distributed training cannot be tested")
    out = tmp_path_factory.mktemp("ddp")
    c1_data.save(out / "data.npz")
    save_config(_tiny(), out / "tiny.toml")
    (out / "runs" / "full").mkdir(parents=True)
    (out / "runs" / "full" / "mine.txt").write_text("a file of the user's\n")
    (out / "worker.py").write_text(_WORKER)
    env = {k: v for k, v in os.environ.items() if k not in TORCHRUN_ENV}
    env["OMP_NUM_THREADS"] = "1"
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-addr",
        "127.0.0.1",
        "--master-port",
        str(_free_port()),
        str(out / "worker.py"),
        str(out),
        str(out / "data.npz"),
        str(out / "tiny.toml"),
    ]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    ranks = [json.loads((out / f"rank{r}.json").read_text()) for r in range(2)]
    return {"out": out, "ranks": ranks, "stdout": done.stdout, "stderr": done.stderr}


@pytest.fixture(scope="module")
def one_process(
    tmp_path_factory: pytest.TempPathFactory, two_processes: dict
) -> dict:  # the reference: the same command line, one process
    out = two_processes["out"]
    ref = tmp_path_factory.mktemp("single") / "run"
    clip = torch.nn.utils.clip_grad_norm_
    first: list[np.ndarray] = []

    def first_gradient(params, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        if not first:
            first.append(torch.cat([p.grad.reshape(-1) for p in params]).numpy().copy())
        return clip(params, *args, **kwargs)

    saved = {k: os.environ.pop(k) for k in TORCHRUN_ENV if k in os.environ}
    torch.nn.utils.clip_grad_norm_ = first_gradient
    try:
        argv = ["train", "--data", str(out / "data.npz"), "--config", str(out / "tiny.toml")]
        code = main([*argv, "--out", str(ref), "--device", "cpu", "--threads", "1"])
    finally:
        torch.nn.utils.clip_grad_norm_ = clip
        os.environ.update(saved)
    assert code == 0
    return {"run": ref, "gradient": first[0]}


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_first_step_gradient_is_the_single_process_gradient_of_the_whole_batch(
    two_processes: dict, one_process: dict
) -> None:
    out, single = two_processes["out"], one_process["gradient"]
    averaged = [np.load(out / f"averaged{r}.npy") for r in range(2)]
    local = [np.load(out / f"local{r}.npy") for r in range(2)]
    scale = float(np.abs(single).max())
    error = float(np.abs(averaged[0] - single).max()) / scale
    print(f"first-step gradient: max |2-process - 1-process| / max |g| = {error:.3g}")
    assert error < 1e-6  # measured ~1e-16 (float64); the 1e-6 of the design
    assert np.array_equal(averaged[0], averaged[1])  # one step on every rank
    # The check can fail: each rank's own half-batch gradient is far from the whole one's,
    # and so would be a sum instead of a mean, or shards drawn from per-rank generators.
    for g in local:
        assert float(np.abs(g - single).max()) / scale > 1e-3
    assert float(np.abs(local[0] + local[1] - single).max()) / scale > 0.5


def test_two_processes_train_like_one(two_processes: dict, one_process: dict) -> None:
    run, ref = two_processes["out"] / "runs" / "ddp", one_process["run"]
    rows, expected = _rows(run), _rows(ref)
    assert [r["epoch"] for r in rows] == list(range(EPOCHS))  # one writer, one row an epoch
    worst = 0.0
    for got, want in zip(rows, expected, strict=True):
        for key in ("total", "l1", "l3", "val_error", "best_val_error", "lr"):
            worst = max(worst, abs(got[key] - want[key]) / abs(want[key]))
    print(f"metrics rows: max relative difference {worst:.3g} over {EPOCHS} epochs")
    assert worst < 1e-9
    a = load_checkpoint(run / "best.safetensors").model.state_dict()
    b = load_checkpoint(ref / "best.safetensors").model.state_dict()
    assert max(float((a[k] - b[k]).abs().max()) for k in a) < 1e-9
    # The loss falls: validation below the untrained model's, L1 down at the same window.
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stopped"] == "epochs" and summary["processes"] == 2
    assert summary["best_validation_error"] < summary["initial_validation_error"]
    assert rows[-1]["l1"] < rows[1]["l1"] and rows[1]["window"] == rows[-1]["window"]


def test_rank_0_alone_writes_and_every_rank_agrees(two_processes: dict) -> None:
    zero, one = two_processes["ranks"]
    assert one["writes"] == []
    written = {w.split(" ", 1)[1] for w in zero["writes"]}
    assert {"ddp/metrics.jsonl", "ddp/summary.json", "ddp/.lock"} <= written
    assert not any(w.startswith("full") for w in written)  # the user's folder untouched
    names = sorted(p.name for p in (two_processes["out"] / "runs" / "ddp").iterdir())
    assert names == sorted(
        [".lock", "best.safetensors", "config.toml", "last.safetensors", "metrics.jsonl"]
        + ["source.json", "summary.json"]
    )
    # Refused folder: exit 2 on both; Ctrl-C on rank 1 alone: 130 on both; resumed: 0.
    assert zero["codes"] == one["codes"] == [2, 130, 0]
    assert zero["interrupted"] == "interrupted" and zero["rows_saved"] == 2
    assert zero["digests"] == one["digests"] and len(zero["digests"]) == 2
    assert "rank 0 stopped" in two_processes["stderr"]
    assert "not empty" in two_processes["stderr"]
    assert two_processes["stdout"].count("training stopped") == 2  # rank 0 reports, alone


def test_interrupted_run_resumed_under_torchrun_is_the_uninterrupted_run(
    two_processes: dict, one_process: dict
) -> None:
    run = two_processes["out"] / "runs" / "ddp"
    assert "resuming" in two_processes["stdout"] + two_processes["stderr"]
    last = load_checkpoint(run / "last.safetensors")
    assert last.info["epoch"] == EPOCHS - 1
    ref = load_checkpoint(one_process["run"] / "last.safetensors")
    assert last.info["rng_state"] == ref.info["rng_state"]  # every window drawn the same
    a, b = last.model.state_dict(), ref.model.state_dict()
    assert max(float((a[k] - b[k]).abs().max()) for k in a) < 1e-9
    assert math.isclose(last.info["seconds"], _rows(run)[-1]["seconds"])
