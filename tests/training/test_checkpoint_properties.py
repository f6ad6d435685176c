"""Property tests of the checkpoint reader: valid checkpoints of tiny models round-trip
exactly; mutated ones (flipped bytes, truncation, edited headers, wrong or missing tensors)
load or raise a one-line FlinnError, never another exception and never a big allocation."""

from __future__ import annotations

import json
import resource
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from flinn.errors import FlinnError
from flinn.models import FLNet, ModelConfig
from flinn.training import load_checkpoint, save_checkpoint

torch.set_num_threads(1)

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

widths = st.lists(st.integers(1, 5), max_size=2).map(tuple)
configs = st.builds(
    ModelConfig,
    alpha_hidden=widths,
    beta_hidden=widths,
    coupling_hidden=widths,
    blocks=st.integers(1, 2),
    s_bound=st.floats(0.1, 3.0),
    rate_scale=st.none() | st.floats(0.1, 1e3),
    dtype=st.sampled_from(["float32", "float64"]),
    input_form=st.sampled_from(["alpha-beta", "gamma-beta"]),
)
json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=6),
)
json_values = st.recursive(
    json_scalars,
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=8,
)
infos = st.dictionaries(st.text(max_size=6), json_values, max_size=4)


def _build(n: int, dt: float, config: ModelConfig, seed: int, with_optimizer: bool):
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = FLNet(n, dt, config)
        x = torch.randn(20, n, dtype=torch.float64) * 2 + 1
        model.from_data_statistics(x, torch.randn(20, dtype=torch.float64))
        with torch.no_grad():
            for p in model.parameters():
                p.add_(0.1 * torch.randn_like(p))
        optimizer = None
        if with_optimizer:
            optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
            model.predict(torch.randn(2, 3, n), torch.randn(2, 3)).sum().backward()
            optimizer.step()
    return model, optimizer


checkpoints = st.fixed_dictionaries(
    {
        "n": st.integers(1, 3),
        "dt": st.floats(1e-4, 1.0),
        "config": configs,
        "seed": st.integers(0, 2**31),
        "with_optimizer": st.booleans(),
    }
)


@SETTINGS
@given(checkpoints, infos)
def test_valid_checkpoints_round_trip_exactly(spec: dict, info: dict) -> None:
    model, optimizer = _build(**spec)
    # A step that overflowed float32 gives non-finite weights, which loading refuses (tested
    # in test_checkpoint.py): such a file is not a valid checkpoint.
    assume(all(bool(torch.isfinite(p).all()) for p in model.parameters()))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.safetensors"
        save_checkpoint(path, model, info, optimizer)
        ckpt = load_checkpoint(path, expect_n=spec["n"])
    assert ckpt.model.config == model.config and ckpt.model.dt == model.dt
    assert ckpt.info == info
    saved, loaded = model.state_dict(), ckpt.model.state_dict()
    assert saved.keys() == loaded.keys()
    for key, value in saved.items():
        assert loaded[key].dtype == value.dtype and _same_bits(loaded[key], value), key
    if optimizer is None:
        assert ckpt.optimizer_state is None
    else:
        restored = torch.optim.Adam(ckpt.model.parameters(), lr=1e-3)
        restored.load_state_dict(ckpt.optimizer_state)
        original, again = optimizer.state_dict(), restored.state_dict()
        assert original["param_groups"] == again["param_groups"]
        for idx, entries in original["state"].items():
            for name, value in entries.items():
                assert _same_bits(again["state"][idx][name], value), (idx, name)


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Bit-for-bit equal, NaN included (an Adam step at a large rate can make NaN weights,
    and those must round-trip too)."""
    return torch.equal(torch.isnan(a), torch.isnan(b)) and torch.equal(
        torch.nan_to_num(a, nan=0.0), torch.nan_to_num(b, nan=0.0)
    )


# -- mutations ---------------------------------------------------------------------------

huge_or_odd = st.one_of(
    json_values,
    st.integers(-(2**64), 2**64),
    st.sampled_from([0, -1, 10**7, 10**12, 2**63, 1e300, 4097, 65, 200000]),
    st.lists(st.sampled_from([1, 4096, 200000, 10**9, 0, -3, True, 2.5, "8"]), max_size=20),
)
MODEL_FIELDS = [f for f in asdict(ModelConfig())]
header_edits = st.tuples(
    st.sampled_from(
        ["n", "dt", "info", "model_config", "optimizer_param_groups", "extra"]
        + [f"model_config.{f}" for f in MODEL_FIELDS]
    ),
    huge_or_odd,
)


def _edit_header(header: dict[str, Any], where: str, value: Any) -> None:
    if where.startswith("model_config.") and isinstance(header.get("model_config"), dict):
        header["model_config"][where.split(".", 1)[1]] = value
    else:
        header[where] = value


dtypes = st.sampled_from([torch.float32, torch.float64, torch.float16, torch.int64, torch.bool])
tensor_edits = st.one_of(
    st.tuples(st.just("drop"), st.integers(0, 10**6)),
    st.tuples(
        st.just("reshape"),
        st.integers(0, 10**6),
        st.lists(st.integers(0, 6), max_size=3),
        dtypes,
    ),
    st.tuples(
        st.just("add"),
        st.sampled_from(["model.extra", "optim.0.extra", "optim.x.y", "optim.999.exp_avg", "z"]),
        st.lists(st.integers(0, 6), max_size=3),
        dtypes,
    ),
)
byte_edits = st.one_of(
    st.tuples(
        st.just("flip"),
        st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), min_size=1, max_size=8),
    ),
    st.tuples(st.just("truncate"), st.integers(0, 10**6)),
    st.tuples(st.just("append"), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("length"), st.integers(0, 2**64 - 1)),
)
raw_headers = st.one_of(
    st.text(max_size=40),
    st.integers(1, 3000).map(lambda k: "[" * k + "]" * k),
    st.integers(1, 3000).map(lambda k: '{"n": ' + "[" * k + "]" * k + "}"),
    st.integers(1, 6000).map(lambda k: '{"n": ' + "9" * k + "}"),
)
mutations = st.one_of(
    st.tuples(st.just("header"), st.lists(header_edits, min_size=1, max_size=3)),
    st.tuples(st.just("raw"), raw_headers),
    st.tuples(st.just("tensors"), st.lists(tensor_edits, min_size=1, max_size=3)),
    st.tuples(st.just("bytes"), byte_edits),
)


def _mutate(src: Path, dst: Path, mutation: tuple) -> None:
    kind, what = mutation
    if kind == "bytes":
        data = bytearray(src.read_bytes())
        op = what[0]
        if op == "flip":
            for where, mask in what[1]:
                data[min(int(where * len(data)), len(data) - 1)] ^= mask
        elif op == "truncate":
            data = data[: what[1] % len(data)]
        elif op == "append":
            data += what[1]
        else:
            data[:8] = what[1].to_bytes(8, "little")
        dst.write_bytes(bytes(data))
        return
    tensors = load_file(str(src))
    with safe_open(str(src), framework="pt") as fh:
        meta = dict(fh.metadata())
    if kind == "header":
        header = json.loads(meta["header"])
        for where, value in what:
            _edit_header(header, where, value)
        meta["header"] = json.dumps(header)
    elif kind == "raw":
        meta["header"] = what
    else:
        for edit in what:
            names = sorted(tensors)
            if edit[0] == "drop" and names:
                tensors.pop(names[edit[1] % len(names)])
            elif edit[0] == "reshape" and names:
                tensors[names[edit[1] % len(names)]] = torch.zeros(edit[2], dtype=edit[3])
            elif edit[0] == "add":
                tensors[edit[1]] = torch.zeros(edit[2], dtype=edit[3])
    save_file(tensors, str(dst), metadata=meta)


def _max_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


@settings(SETTINGS, max_examples=100)
@given(checkpoints, mutations)
def test_mutated_checkpoints_load_or_fail_cleanly(spec: dict, mutation: tuple) -> None:
    model, optimizer = _build(**spec)
    with tempfile.TemporaryDirectory() as tmp:
        good, bad = Path(tmp) / "good.safetensors", Path(tmp) / "bad.safetensors"
        save_checkpoint(good, model, {"epoch": 1}, optimizer)
        _mutate(good, bad, mutation)
        before, start = _max_rss_mib(), time.perf_counter()
        try:
            ckpt = load_checkpoint(bad)
        except FlinnError as exc:
            message = str(exc)
            assert message and "\n" not in message, message
            event(f"{mutation[0]}: refused")
        else:
            event(f"{mutation[0]}: loaded")
            # What loads is a working model of the size the file holds.
            assert ckpt.model.n <= 64
            ckpt.model.predict(torch.zeros(1, 2, ckpt.model.n), torch.zeros(1, 2))
        assert time.perf_counter() - start < 10.0
        assert _max_rss_mib() - before < 200.0  # never a big allocation
