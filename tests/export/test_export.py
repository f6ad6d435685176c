"""Exported controllers and model parts agree with the Python ones (ONNX, TorchScript, numpy)."""

from __future__ import annotations

import builtins
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from flinn.errors import FlinnError
from flinn.export import NumpyController, OnnxController, export_controller, export_model_parts
from flinn.export.numpy_runtime import NumpyModel
from flinn.models import FLNet

torch.set_num_threads(1)
ModelFactory = Callable[..., FLNet]
ControllerFactory = Callable[..., Any]
# torch 2.13 deprecates TorchScript, which the torchscript format is for (libtorch targets).
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")


def _states(model: FLNet, count: int, seed: int) -> np.ndarray:
    lo, hi = model.x_min.double().numpy(), model.x_max.double().numpy()
    return np.random.default_rng(seed).uniform(lo, hi, size=(count, 2))


def _loop(step, x: np.ndarray, steps: int = 5) -> list[np.ndarray]:  # noqa: ANN001
    """Inputs of ``steps`` calls from the states x (held), the integrator fed back."""
    q = np.zeros(len(x))
    out = []
    for k in range(steps):
        u, q, *_ = step(x + 0.01 * k, q)
        out.append(np.asarray(u, dtype=np.float64))
    return out


def _python(ctrl, x: np.ndarray, steps: int = 5) -> list[np.ndarray]:  # noqa: ANN001
    ctrl.reset(len(x))
    return [np.asarray(ctrl(x + 0.01 * k)) for k in range(steps)]


@pytest.mark.parametrize("batch", [1, 1024])
def test_onnx_controller_matches_python(
    tmp_path: Path, batch: int, make_model: ModelFactory, make_controller: ControllerFactory
) -> None:
    model = make_model()
    ctrl = make_controller(model)
    path = export_controller(ctrl, "onnx", tmp_path / "ctrl.onnx")
    x = _states(model, batch, seed=batch)
    runner = OnnxController(path)
    got, want = _loop(runner.step, x), _python(ctrl, x)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-5)
    flags = runner.step(x, np.zeros(batch))
    ctrl.reset(batch)
    ctrl(x)
    np.testing.assert_array_equal(flags[2].astype(bool), ctrl.last_flags.x_outside)
    np.testing.assert_array_equal(flags[4].astype(bool), ctrl.last_flags.saturated)


def test_numpy_evaluator_matches_torch_in_float64(
    tmp_path: Path, make_model: ModelFactory, make_controller: ControllerFactory
) -> None:
    model = make_model("float64")
    ctrl = make_controller(model, u_limit=0.2)  # some inputs clip: the anti-windup path runs
    path = export_controller(ctrl, "numpy", tmp_path / "ctrl.npz")
    x = _states(model, 64, seed=3) * 1.5  # some states leave the training box
    runner = NumpyController.load(path)
    for g, w in zip(_loop(runner.step, x), _python(ctrl, x), strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-10)
    _, _, x_out, u_out, sat = runner.step(x, np.zeros(64))
    ctrl.reset(64)
    ctrl(x)
    assert sat.any() and x_out.any()
    np.testing.assert_array_equal(x_out, ctrl.last_flags.x_outside)
    np.testing.assert_array_equal(u_out, ctrl.last_flags.u_outside)
    np.testing.assert_array_equal(sat, ctrl.last_flags.saturated)


def test_numpy_model_parts_match_torch(tmp_path: Path, make_model: ModelFactory) -> None:
    model = make_model("float64")
    path = export_model_parts(model, "numpy", tmp_path / "model.npz")
    with np.load(path, allow_pickle=False) as data:
        import json

        meta = json.loads(str(data["__meta__"]))
        weights = {k: data[k] for k in data.files if k != "__meta__"}
    parts = NumpyModel(weights, meta)
    x = torch.tensor(_states(model, 32, seed=5))
    with torch.no_grad():
        z = model.phi(x)
        np.testing.assert_allclose(parts.phi(x.numpy()), z.numpy(), rtol=0, atol=1e-10)
        np.testing.assert_allclose(parts.phi_inverse(z.numpy()), x.numpy(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(parts.alpha(x.numpy()), model.alpha(x).numpy(), atol=1e-10)
        np.testing.assert_allclose(parts.beta(x.numpy()), model.beta(x).numpy(), atol=1e-10)
        np.testing.assert_allclose(parts.A, model.A.numpy(), atol=1e-14)


def test_torchscript_and_onnx_model_parts(tmp_path: Path, make_model: ModelFactory) -> None:
    model = make_model()
    x = torch.tensor(_states(model, 8, seed=7), dtype=torch.float32)
    with torch.no_grad():
        want = [model.phi(x), model.phi_inverse(x), model.alpha(x), model.beta(x), model.A]
    scripted = torch.jit.load(str(export_model_parts(model, "torchscript", tmp_path / "m.pt")))
    import onnxruntime as ort

    session = ort.InferenceSession(str(export_model_parts(model, "onnx", tmp_path / "m.onnx")))
    onnx_out = session.run(None, {"x": x.numpy(), "z": x.numpy()})
    with torch.no_grad():
        ts_out = scripted(x, x)
    for w, t, o in zip(want, ts_out, onnx_out, strict=False):
        np.testing.assert_allclose(t.numpy(), w.numpy(), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(o, w.numpy(), rtol=1e-5, atol=1e-5)


def test_torchscript_controller_matches_python(
    tmp_path: Path, make_model: ModelFactory, make_controller: ControllerFactory
) -> None:
    model = make_model()
    ctrl = make_controller(model)
    scripted = torch.jit.load(str(export_controller(ctrl, "torchscript", tmp_path / "c.pt")))
    x = _states(model, 16, seed=9)

    def step(xs: np.ndarray, q: np.ndarray) -> list[np.ndarray]:
        with torch.no_grad():
            out = scripted(
                torch.tensor(xs, dtype=torch.float32), torch.tensor(q, dtype=torch.float32)
            )
        return [o.numpy() for o in out]

    for g, w in zip(_loop(step, x), _python(ctrl, x), strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-5)


def test_missing_export_extra_is_one_clear_error(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    make_model: ModelFactory,
    make_controller: ControllerFactory,
) -> None:
    real_import = builtins.__import__

    def no_onnx(name: str, *args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        if name.split(".")[0] in ("onnx", "onnxscript"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_onnx)
    with pytest.raises(FlinnError, match=r"flinn\[export\]"):
        export_controller(make_controller(make_model()), "onnx", tmp_path / "c.onnx")
    assert not (tmp_path / "c.onnx").exists()


def test_unknown_format_is_refused(
    tmp_path: Path, make_model: ModelFactory, make_controller: ControllerFactory
) -> None:
    with pytest.raises(FlinnError, match="format"):
        export_controller(make_controller(make_model()), "pickle", tmp_path / "c.pkl")


@pytest.mark.filterwarnings("ignore:x_eq = .* outside:UserWarning")  # a tiny training box
def test_cli_export_writes_a_controller_that_runs(
    tmp_path: Path, make_model: ModelFactory, capsys: pytest.CaptureFixture[str]
) -> None:
    from flinn import cli
    from flinn.training import save_checkpoint

    model = make_model()
    save_checkpoint(tmp_path / "m.safetensors", model)
    out = tmp_path / "ctrl.npz"
    argv = ["export", "--model", str(tmp_path / "m.safetensors"), "--format", "numpy"]
    assert cli.main([*argv, "--out", str(out)]) == 2  # no design given
    assert cli.main([*argv, "--out", str(out), "--poles", "3", "-4"]) == 2
    assert "continuous-time poles in 1/s and must be negative, got 3, -4" in capsys.readouterr().err
    assert cli.main([*argv, "--out", str(out), "--lqr", "1", "1"]) == 2
    assert "2 diagonal entries of Q and one R (3 numbers), got 2" in capsys.readouterr().err
    assert cli.main([*argv, "--out", str(out), "--poles", "-3", "-4"]) == 0
    runner = NumpyController.load(out)
    runner.reset(3)
    assert runner(_states(model, 3, seed=1)).shape == (3,)
    parts = tmp_path / "parts.onnx"
    assert cli.main([*argv[:4], "onnx", "--what", "model", "--out", str(parts)]) == 0
    assert parts.stat().st_size > 1000
