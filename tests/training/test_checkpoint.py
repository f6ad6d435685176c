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
