"""Exported controllers and model parts of a model with m >= 2 inputs agree with the Python ones."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from flinn import FLNet  # the model flinn hands out: the network with .controller
from flinn.export import (
    CController,
    NumpyController,
    OnnxController,
    compile_controller,
    export_controller,
    export_model_parts,
)
from flinn.export.numpy_runtime import VERSION_MULTI, NumpyModel
from flinn.feedback import poles_from_continuous
from flinn.models import ModelConfig

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")

N, M, INDICES = 3, 2, (2, 1)
NOISE = 0.1
#: The five poles of the augmented loop (the n states and the m integrators), 1/s. Faster
#: ones give larger gains, and float32 round-off in the networks grows with them: the check
#: compares two float32 evaluations to 1e-5, which holds only while |K| stays moderate.
POLES = [-1.0, -1.5, -2.0, -2.5, -3.0]


def _model(dtype: str = "float32", form: str = "alpha-beta") -> FLNet:
    config = ModelConfig(
        alpha_hidden=(16,),
        beta_hidden=(16,),
        coupling_hidden=(16,),
        dtype=dtype,
        inputs=M,
        indices=INDICES,
        input_form=form,
    )
    model = FLNet(N, 0.005, config)
    torch.manual_seed(0)
    with torch.no_grad():  # away from the identity-like start: L, U and alpha all matter
        for name, p in model.named_parameters():
            # (A, B) stay the block chain: a random pair gives an ill-conditioned design
            # whose float32 round-off alone exceeds the 1e-5 the check asks for.
            if not name.startswith("linear."):
                p.add_(NOISE * torch.randn_like(p))
    rng = np.random.default_rng(0)
    x = torch.tensor(rng.uniform(-1.0, 1.0, size=(200, N)) * [1.0, 2.0, 0.5])
    u = torch.tensor(rng.normal(size=(200, M)) * [1.0, 3.0] + [0.2, -0.1])
    return model.from_data_statistics(x, u).eval()


def _controller(model: FLNet, u_limit: object = (5.0, 8.0)):  # noqa: ANN202
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # x_eq may lie outside the tiny training box
        poles = poles_from_continuous(POLES, model.dt)
        return model.controller(poles=poles, u_limit=u_limit)


def _states(model: FLNet, count: int, seed: int, scale: float = 1.0) -> np.ndarray:
    lo, hi = model.x_min.double().numpy(), model.x_max.double().numpy()
    return scale * np.random.default_rng(seed).uniform(lo, hi, size=(count, N))


def _loop(step, x: np.ndarray, steps: int = 5) -> list[list[np.ndarray]]:  # noqa: ANN001
    """Every output of ``steps`` calls from the states x (moved a little), q_next fed back."""
    q = np.zeros((len(x), M))
    out = []
    for k in range(steps):
        res = [np.asarray(r, dtype=np.float64) for r in step(x + 0.01 * k, q)]
        q = res[1]
        out.append(res)
    return out


def _python(ctrl, x: np.ndarray, steps: int = 5) -> list[list[np.ndarray]]:  # noqa: ANN001
    """``[u, q after the call, x_outside, u_outside, saturated]`` of the Python controller."""
    ctrl.reset(len(x))
    out = []
    for k in range(steps):
        u = np.asarray(ctrl(x + 0.01 * k))
        f = ctrl.last_flags
        out.append([u, ctrl.integrator, f.x_outside, f.u_outside, f.saturated])
    return out


def _check(got: list, want: list, tol: float) -> None:
    for g, w in zip(got, want, strict=True):
        assert g[0].shape == w[0].shape == (len(w[0]), M)
        np.testing.assert_allclose(g[0], w[0], rtol=tol, atol=tol)  # u
        np.testing.assert_allclose(g[1], w[1], rtol=tol, atol=tol)  # q_next
        for k in (2, 3, 4):  # the flags
            np.testing.assert_array_equal(g[k].astype(bool), w[k])


def _torchscript_step(path: Path):  # noqa: ANN202
    scripted = torch.jit.load(str(path))

    def step(x: np.ndarray, q: np.ndarray) -> list[np.ndarray]:
        with torch.no_grad():
            out = scripted(
                torch.tensor(x, dtype=torch.float32), torch.tensor(q, dtype=torch.float32)
            )
        return [o.numpy() for o in out]

    return step


@pytest.mark.parametrize("batch", [1, 1024])
@pytest.mark.parametrize("fmt", ["onnx", "torchscript", "numpy", "c"])
def test_controller_matches_python_in_float32(tmp_path: Path, fmt: str, batch: int) -> None:
    if fmt == "onnx":
        pytest.importorskip("onnxruntime", reason="onnxruntime is not installed")
    if fmt == "c" and not _has_compiler():
        pytest.skip("no C compiler on PATH")
    model = _model()
    ctrl = _controller(model)
    path = export_controller(ctrl, fmt, tmp_path / f"ctrl.{fmt}")
    if fmt == "onnx":
        step = OnnxController(path).step
    elif fmt == "torchscript":
        step = _torchscript_step(path)
    elif fmt == "c":
        step = CController(compile_controller(path)).step
    else:
        step = NumpyController.load(path).step
    x = _states(model, batch, seed=batch, scale=1.3)  # some states leave the training box
    want = _python(ctrl, x)
    if batch == 1024:  # the limits, the anti-windup and the box all act somewhere
        assert all(w[4].any() and not w[4].all() for w in want)
        assert want[0][2].any()
        # some integrator froze (an unchanged float64 value with a nonzero error) ...
        assert any((want[k][1] == want[k - 1][1]).any() for k in range(1, len(want)))
        # ... and some ran
        assert all((want[k][1] != want[k - 1][1]).any() for k in range(1, len(want)))
    _check(_loop(step, x), want, tol=1e-5)


def _has_compiler() -> bool:
    return any(shutil.which(c) for c in ("cc", "gcc", "clang"))


@pytest.mark.parametrize("form", ["alpha-beta", "gamma-beta"])
def test_c_controller_matches_python_in_float64(tmp_path: Path, form: str) -> None:
    if not _has_compiler():
        pytest.skip("no C compiler on PATH")
    model = _model("float64", form=form)
    ctrl = _controller(model, u_limit=0.5)
    runner = CController(compile_controller(export_controller(ctrl, "c", tmp_path / "c.c")))
    x = _states(model, 64, seed=3, scale=1.5)
    want = _python(ctrl, x)
    assert want[0][4].any() and want[0][2].any()
    _check(_loop(runner.step, x), want, tol=1e-10)


def test_numpy_controller_matches_python_in_float64(tmp_path: Path) -> None:
    model = _model("float64", form="gamma-beta")
    ctrl = _controller(model, u_limit=0.5)
    path = export_controller(ctrl, "numpy", tmp_path / "ctrl.npz")
    runner = NumpyController.load(path)
    x = _states(model, 64, seed=3, scale=1.5)
    want = _python(ctrl, x)
    assert want[0][4].any() and want[0][2].any()
    _check(_loop(runner.step, x), want, tol=1e-10)
    runner.reset(64)  # the stateful call keeps the integrators as the Python controller does
    ctrl.reset(64)
    for k in range(3):
        np.testing.assert_allclose(runner(x + 0.01 * k), ctrl(x + 0.01 * k), atol=1e-10)


def test_numpy_header_records_inputs_indices_and_outputs(tmp_path: Path) -> None:
    ctrl = _controller(_model())
    path = export_controller(ctrl, "numpy", tmp_path / "ctrl.npz")
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["__meta__"]))
    assert meta["version"] == VERSION_MULTI
    assert (meta["m"], meta["indices"]) == (M, list(INDICES))
    assert meta["controller"]["outputs"] == [0, 2]
    assert np.asarray(meta["controller"]["K"]).shape == (M, N)
    assert np.asarray(meta["controller"]["K_i"]).shape == (M, M)
    assert np.asarray(meta["B"]).shape == (N, M)


def _parts_want(model: FLNet, x: torch.Tensor) -> list[torch.Tensor]:
    with torch.no_grad():
        return [model.phi(x), model.phi_inverse(x), model.alpha(x), model.beta(x), model.A, model.B]


@pytest.mark.parametrize("form", ["alpha-beta", "gamma-beta"])
def test_numpy_model_parts_match_torch(tmp_path: Path, form: str) -> None:
    model = _model("float64", form=form)
    path = export_model_parts(model, "numpy", tmp_path / "model.npz")
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["__meta__"]))
        weights = {k: data[k] for k in data.files if k != "__meta__"}
    parts = NumpyModel(weights, meta)
    assert (parts.m, parts.indices) == (M, INDICES)
    x = torch.tensor(_states(model, 32, seed=5))
    got = [parts.phi, parts.phi_inverse, parts.alpha, parts.beta]
    want = _parts_want(model, x)
    for g, w in zip(got, want, strict=False):
        np.testing.assert_allclose(g(x.numpy()), w.numpy(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(parts.A, want[4].numpy(), atol=1e-14)
    np.testing.assert_allclose(parts.B, want[5].numpy(), atol=1e-14)


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_graph_model_parts_match_torch(tmp_path: Path, fmt: str) -> None:
    if fmt == "onnx":
        ort = pytest.importorskip("onnxruntime", reason="onnxruntime is not installed")
    model = _model(form="gamma-beta")
    x = torch.tensor(_states(model, 8, seed=7), dtype=torch.float32)
    want = _parts_want(model, x)
    path = export_model_parts(model, fmt, tmp_path / f"m.{fmt}")
    if fmt == "onnx":
        got = ort.InferenceSession(str(path)).run(None, {"x": x.numpy(), "z": x.numpy()})
    else:
        with torch.no_grad():
            got = [t.numpy() for t in torch.jit.load(str(path))(x, x)]
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape
        np.testing.assert_allclose(g, w.numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.filterwarnings("ignore:x_eq = .* outside:UserWarning")  # a tiny training box
def test_cli_exports_a_multi_input_controller(tmp_path: Path, capsys) -> None:  # noqa: ANN001
    from flinn import cli
    from flinn.training import save_checkpoint

    model = _model()
    save_checkpoint(tmp_path / "m.safetensors", model)
    out = tmp_path / "ctrl.npz"
    argv = ["export", "--model", str(tmp_path / "m.safetensors"), "--format", "numpy"]
    poles = ["--poles", "-3", "-4", "-5"]
    assert cli.main([*argv, "--out", str(out), *poles, "--outputs", "0", "1"]) == 0
    assert "outputs (0, 1)" in capsys.readouterr().out
    runner = NumpyController.load(out)
    assert runner.outputs == [0, 1]
    runner.reset(3)
    assert runner(_states(model, 3, seed=1)).shape == (3, M)
    lqr = ["--lqr", "1", "1", "1", "0.1", "0.2"]  # one R per input
    again = [*argv, "--out", str(out), "--force"]  # the same file, replaced on purpose
    assert cli.main([*again, *lqr, "--u-limit", "2"]) == 0
    assert NumpyController.load(out).outputs == [0, 2]  # the chains' first states
    assert cli.main([*again, *poles, "--outputs", "0"]) == 2
    assert "outputs" in capsys.readouterr().err
    parts = tmp_path / "parts.npz"
    assert cli.main([*argv, "--what", "model", "--out", str(parts)]) == 0
