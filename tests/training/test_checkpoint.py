"""Checkpoints: bit-identical reload; every kind of bad file is refused without running code."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from flinn.errors import CheckpointError
from flinn.models import FLNet, ModelConfig
from flinn.training import load_checkpoint, save_checkpoint


def _model(n: int = 2) -> FLNet:
    torch.manual_seed(0)
    model = FLNet(n, 0.01, ModelConfig(coupling_hidden=(8,), alpha_hidden=(8,), beta_hidden=(8,)))
    model.from_data_statistics(torch.randn(100, n) * 3 + 1, torch.randn(100) * 2)
    with torch.no_grad():
        model.linear.delta_a.add_(0.1 * torch.randn(n, n))
    return model


def test_save_load_gives_bit_identical_predictions(tmp_path: Path) -> None:
    model = _model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.predict(torch.randn(2, 4, 2), torch.randn(2, 4)).sum().backward()
    opt.step()
    save_checkpoint(tmp_path / "m.safetensors", model, {"epoch": 3, "note": "x"}, opt)
    ckpt = load_checkpoint(tmp_path / "m.safetensors")
    x, u = torch.randn(5, 30, 2), torch.randn(5, 30)
    assert torch.equal(ckpt.model.predict(x, u), model.predict(x, u))
    assert ckpt.info == {"epoch": 3, "note": "x"}
    assert ckpt.model.config == model.config and ckpt.model.dt == model.dt
    restored = torch.optim.Adam(ckpt.model.parameters(), lr=1e-3)
    restored.load_state_dict(ckpt.optimizer_state)
    saved, original = restored.state_dict()["state"], opt.state_dict()["state"]
    assert saved.keys() == original.keys()
    for key in original:
        assert torch.equal(saved[key]["exp_avg_sq"], original[key]["exp_avg_sq"])


def test_missing_truncated_and_foreign_files(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.safetensors")
    save_checkpoint(tmp_path / "m.safetensors", _model())
    data = (tmp_path / "m.safetensors").read_bytes()
    (tmp_path / "cut.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="not a readable flinn checkpoint"):
        load_checkpoint(tmp_path / "cut.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x00garbage" * 50)
    with pytest.raises(CheckpointError, match="not a readable flinn checkpoint"):
        load_checkpoint(tmp_path / "junk.safetensors")
    save_file({"w": torch.zeros(2)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(CheckpointError, match="not a flinn checkpoint"):
        load_checkpoint(tmp_path / "other.safetensors")


def test_wrong_state_dimension(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "m.safetensors", _model(2))
    with pytest.raises(CheckpointError, match="for 2 states, but 3 were expected"):
        load_checkpoint(tmp_path / "m.safetensors", expect_n=3)


def test_weights_that_do_not_match_their_description(tmp_path: Path) -> None:
    big = _model()
    save_checkpoint(tmp_path / "m.safetensors", big)
    # Rewrite the file with one tensor of the wrong shape but the original metadata.
    from safetensors import safe_open
    from safetensors.torch import load_file

    tensors = load_file(str(tmp_path / "m.safetensors"))
    with safe_open(str(tmp_path / "m.safetensors"), framework="pt") as fh:
        meta = fh.metadata()
    key = next(k for k in tensors if k.endswith("delta_a"))
    tensors[key] = torch.zeros(5, 5)
    save_file(tensors, str(tmp_path / "bad.safetensors"), metadata=meta)
    with pytest.raises(CheckpointError, match="does not match its model description"):
        load_checkpoint(tmp_path / "bad.safetensors")


class _Planted:
    def __reduce__(self):  # noqa: ANN204 - the pickle protocol
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(_Planted.marker),))


def test_a_planted_pickle_is_not_executed(tmp_path: Path) -> None:
    _Planted.marker = str(tmp_path / "pwned")
    payload = tmp_path / "evil.safetensors"
    with open(payload, "wb") as fh:
        pickle.dump({"model": _Planted()}, fh)
    torch.save({"model": _Planted()}, tmp_path / "evil2.safetensors")
    for path in (payload, tmp_path / "evil2.safetensors"):
        with pytest.raises(CheckpointError):
            load_checkpoint(path)
    assert not (tmp_path / "pwned").exists()
    # the trap is real: unpickling it does create the marker
    with open(payload, "rb") as fh:
        pickle.load(fh)  # noqa: S301 - deliberately, to prove the payload works
    assert (tmp_path / "pwned").exists()


def _rewrite(src: Path, dst: Path, edit_header=None, edit_tensors=None, raw_header=None) -> Path:
    """Copy checkpoint ``src`` to ``dst`` with its JSON header and/or tensors edited."""
    import json

    from safetensors import safe_open
    from safetensors.torch import load_file

    tensors = load_file(str(src))
    with safe_open(str(src), framework="pt") as fh:
        meta = dict(fh.metadata())
    if edit_header is not None:
        header = json.loads(meta["header"])
        edit_header(header)
        meta["header"] = json.dumps(header)
    if raw_header is not None:
        meta["header"] = raw_header
    if edit_tensors is not None:
        edit_tensors(tensors)
    save_file(tensors, str(dst), metadata=meta)
    return dst


def _set_config(**fields):
    return lambda header: header["model_config"].update(fields)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (_set_config(alpha_hidden=[200000, 200000]), "alpha_hidden must have at most"),  # 160 GB
        (_set_config(coupling_hidden=[8] * 100), "coupling_hidden must have at most"),
        (_set_config(blocks=10_000_000), "blocks for 2 states"),  # used to hang building it
        (_set_config(blocks=1e7), "ModelConfig.blocks"),
        (_set_config(blocks=True), "ModelConfig.blocks"),
        (_set_config(alpha_hidden=[4096, 4096]), "needs at least"),  # within limits, not in file
        (_set_config(blocks=3), "needs at least"),
        (_set_config(dtype=["float32"]), "ModelConfig.dtype"),
        (_set_config(magic=1), "no field"),
        (lambda h: h.update(n=10**9), "n must be an int"),
        (lambda h: h.update(n=True), "n must be an int"),
        (lambda h: h.update(n="2"), "n must be an int"),
        (lambda h: h.update(dt="0.01"), "dt must be a positive number"),
        (lambda h: h.update(dt=float("nan")), "dt must be a positive number"),
        (lambda h: h.update(dt=-1.0), "dt must be a positive number"),
        (lambda h: h.update(model_config=[1, 2]), "table of fields"),
        (lambda h: h.pop("model_config"), "incomplete model description"),
        (lambda h: h.update(info=[1]), "info is not a JSON object"),
    ],
)
def test_hostile_architectures_are_refused_before_building(
    tmp_path: Path, edit, message: str
) -> None:
    import time

    save_checkpoint(tmp_path / "m.safetensors", _model())
    bad = _rewrite(tmp_path / "m.safetensors", tmp_path / "bad.safetensors", edit_header=edit)
    start = time.perf_counter()
    with pytest.raises(CheckpointError, match=message) as info:
        load_checkpoint(bad)
    assert time.perf_counter() - start < 5.0
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ("[" * 100_000 + "]" * 100_000, "damaged header"),  # was a RecursionError
        ('{"n": ' + "[" * 40 + "]" * 40 + "}", "nested deeper"),
        ('{"n": ' + "1" * 5000 + "}", "damaged header"),  # int too long to convert
        ('{"n": "' + "x" * (2**20 + 10) + '"}', "header of"),
        ("[1, 2]", "not a JSON object"),
        ("{not json", "damaged header"),
    ],
)
def test_bounded_json_header(tmp_path: Path, raw: str, message: str) -> None:
    save_checkpoint(tmp_path / "m.safetensors", _model())
    bad = _rewrite(tmp_path / "m.safetensors", tmp_path / "bad.safetensors", raw_header=raw)
    with pytest.raises(CheckpointError, match=message) as info:
        load_checkpoint(bad)
    assert "\n" not in str(info.value)


def test_a_huge_file_header_length_is_refused_unread(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "m.safetensors", _model())
    data = bytearray((tmp_path / "m.safetensors").read_bytes())
    data[:8] = (2**62).to_bytes(8, "little")
    (tmp_path / "bad.safetensors").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="a header of 4611686018427387904 bytes"):
        load_checkpoint(tmp_path / "bad.safetensors")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.update({"model.linear.delta_a": t["model.linear.delta_a"].double()}), "F64"),
        (lambda t: t.pop("model.linear.delta_b"), "Missing key"),
        (lambda t: t.update({"model.extra": torch.zeros(3)}), "Unexpected key"),
        (lambda t: t.update({"optim.x.exp_avg": torch.zeros(3)}), "damaged optimizer state"),
        (lambda t: t.update({"optim.99.exp_avg": torch.zeros(3)}), "damaged optimizer state"),
    ],
)
def test_tensors_that_do_not_fit_are_one_line_errors(tmp_path: Path, edit, message: str) -> None:
    model = _model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.predict(torch.randn(2, 4, 2), torch.randn(2, 4)).sum().backward()
    opt.step()
    save_checkpoint(tmp_path / "m.safetensors", model, optimizer=opt)
    bad = _rewrite(tmp_path / "m.safetensors", tmp_path / "bad.safetensors", edit_tensors=edit)
    with pytest.raises(CheckpointError, match=message) as info:
        load_checkpoint(bad)
    assert "\n" not in str(info.value)


def test_bad_optimizer_groups(tmp_path: Path) -> None:
    model = _model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    save_checkpoint(tmp_path / "m.safetensors", model, optimizer=opt)
    for groups in ({"params": [0]}, [{"params": [0, 0]}], [{"params": [10**6]}], [3]):
        bad = _rewrite(
            tmp_path / "m.safetensors",
            tmp_path / "bad.safetensors",
            edit_header=lambda h, g=groups: h.update(optimizer_param_groups=g),
        )
        with pytest.raises(CheckpointError, match="bad parameter groups"):
            load_checkpoint(bad)


# ----- integrity: checksums and impossible values (issue 25, defect 6) ----------------------


def _resaved(src: Path, dst: Path, key: str, edit, checksums: str) -> Path:  # noqa: ANN001
    """``src`` with tensor ``key`` edited; ``checksums``: "keep" the old ones, "redo" them
    (a forger's file), or "drop" them (a checkpoint from before checksums)."""
    from safetensors import safe_open

    from flinn.training.checkpoint_integrity import CHECKSUMS_KEY, tensor_checksums

    with safe_open(str(src), framework="pt") as fh:
        meta = dict(fh.metadata())
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    if key:
        tensors[key] = edit(tensors[key].clone())
    if checksums == "redo":
        meta[CHECKSUMS_KEY] = tensor_checksums(tensors)
    elif checksums == "drop":
        meta.pop(CHECKSUMS_KEY)
    save_file(tensors, str(dst), metadata=meta)
    return dst


def _nudge(t: torch.Tensor) -> torch.Tensor:
    t.view(-1)[0] = torch.nextafter(t.view(-1)[0], torch.tensor(torch.inf))  # one ulp
    return t


def test_a_checkpoint_records_a_checksum_of_every_tensor(tmp_path: Path) -> None:
    import json

    from safetensors import safe_open

    model = _model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.predict(torch.randn(2, 4, 2), torch.randn(2, 4)).sum().backward()
    opt.step()
    save_checkpoint(tmp_path / "m.safetensors", model, optimizer=opt)
    with safe_open(str(tmp_path / "m.safetensors"), framework="pt") as fh:
        recorded = json.loads(fh.metadata()["sha256"])
        assert set(recorded) == set(fh.keys()) and any(k.startswith("optim.") for k in recorded)


@pytest.mark.parametrize("key", ["model.alpha_net.net.0.weight", "optim.0.exp_avg"])
def test_one_changed_number_is_refused_by_its_checksum(tmp_path: Path, key: str) -> None:
    model = _model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.predict(torch.randn(2, 4, 2), torch.randn(2, 4)).sum().backward()
    opt.step()
    save_checkpoint(tmp_path / "m.safetensors", model, optimizer=opt)
    bad = _resaved(tmp_path / "m.safetensors", tmp_path / "bad.safetensors", key, _nudge, "keep")
    with pytest.raises(CheckpointError, match="changed after flinn wrote it") as info:
        load_checkpoint(bad)
    assert key in str(info.value) and "\n" not in str(info.value)


def test_a_checkpoint_without_checksums_still_loads(tmp_path: Path) -> None:
    model = _model()
    save_checkpoint(tmp_path / "m.safetensors", model)
    old = _resaved(tmp_path / "m.safetensors", tmp_path / "old.safetensors", "", None, "drop")
    loaded = load_checkpoint(old).model
    x, u = torch.randn(3, 10, 2), torch.randn(3, 10)
    assert torch.equal(loaded.predict(x, u), model.predict(x, u))


def _fill(value: float):  # noqa: ANN202
    return lambda t: t.fill_(value)


@pytest.mark.parametrize(
    ("key", "edit", "message"),
    [
        ("model.beta_net.net.0.weight", _fill(float("nan")), "beta_net.net.0.weight holds NaN"),
        ("model.linear.delta_a", _fill(float("inf")), "delta_a holds NaN or infinite"),
        ("model.u_max", _fill(float("nan")), "u_max is NaN"),
        ("model.u_max", _fill(-1e9), "u_min/u_max is not a box"),
        ("model.x_min", _fill(float("inf")), "x_min/x_max is not a box"),
        ("model.inn.linear.sign", _fill(0.0), "sign must hold only"),
        ("model.inn.linear.permutation", _fill(1.0), "not a permutation"),
        ("model.x_norm.std", _fill(0.0), "std must be positive"),
    ],
)
def test_impossible_values_are_refused_even_with_matching_checksums(
    tmp_path: Path,
    key: str,
    edit,
    message: str,  # noqa: ANN001
) -> None:
    save_checkpoint(tmp_path / "m.safetensors", _model())
    bad = _resaved(tmp_path / "m.safetensors", tmp_path / "bad.safetensors", key, edit, "redo")
    with pytest.raises(CheckpointError, match=message) as info:
        load_checkpoint(bad)
    assert "\n" not in str(info.value)


def test_an_untrained_models_unknown_domain_loads(tmp_path: Path) -> None:
    model = FLNet(2, 0.01, ModelConfig(coupling_hidden=(8,), alpha_hidden=(8,), beta_hidden=(8,)))
    save_checkpoint(tmp_path / "m.safetensors", model)  # x_min = -inf ... u_max = inf
    assert torch.isinf(load_checkpoint(tmp_path / "m.safetensors").model.u_max).all()
