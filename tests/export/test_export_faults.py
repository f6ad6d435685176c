"""A faulty sample (a NaN, or a magnitude float32 cannot hold, in x, q or u_raw) in every
export format: the safe input ``clip(0, lo, hi)``, the integrator kept (0 where q itself is
bad), every flag raised; the other samples of the batch exactly as without it."""

from __future__ import annotations

import importlib.util
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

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
)
from flinn.export.numpy_runtime import FLOAT32_OVERFLOW
from flinn.feedback import poles_from_continuous
from flinn.models import ModelConfig

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")
FORMATS = ["numpy", "torchscript", "onnx", "c"]


def _runner(fmt: str, ctrl: Any, tmp_path: Path) -> Callable[..., list[np.ndarray]]:
    if fmt == "onnx" and importlib.util.find_spec("onnxruntime") is None:
        pytest.skip("onnxruntime is not installed (the [export] extra)")
    if fmt == "c" and not any(shutil.which(c) for c in ("cc", "gcc", "clang")):
        pytest.skip("no C compiler on PATH")
    path = export_controller(ctrl, fmt, tmp_path / f"ctrl.{fmt}")
    if fmt == "numpy":
        step = NumpyController.load(path).step
    elif fmt == "onnx":
        step = OnnxController(path).step
    elif fmt == "c":
        step = CController(compile_controller(path)).step
    else:
        scripted = torch.jit.load(str(path))

        def step(x: np.ndarray, q: np.ndarray) -> tuple:
            with torch.no_grad():
                return scripted(torch.tensor(x).to(ctrl.model.A.dtype), torch.tensor(q))

    return lambda x, q: [np.asarray(r, dtype=np.float64) for r in step(x, q)]


def _model(m: int, dtype: str = "float32") -> FLNet:
    hidden = {"alpha_hidden": (8,), "beta_hidden": (8,), "coupling_hidden": (8,)}
    config = ModelConfig(**hidden, inputs=m, dtype=dtype)
    torch.manual_seed(0)
    model = FLNet(3 if m == 1 else 4, 0.01, config)
    rng = np.random.default_rng(0)
    x = torch.tensor(rng.uniform(-1.0, 1.0, size=(100, model.n)))
    u = torch.tensor(rng.normal(size=(100, m)) if m > 1 else rng.normal(size=100))
    return model.from_data_statistics(x, u).eval()


def _controller(model: FLNet, limit: Any = None) -> Any:
    poles = [-1.0, -1.5, -2.0, -2.5, -3.0, -3.5][: model.n]
    if limit is None:
        limit = (0.5, 2.0) if model.m == 1 else ((0.5, -3.0), (2.0, -1.0))  # (lo, hi)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return model.controller(poles=poles_from_continuous(poles, model.dt), u_limit=limit)


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("fmt", FORMATS)
def test_a_faulty_sample_gets_the_safe_input_and_keeps_its_integrator(
    tmp_path: Path, fmt: str, m: int
) -> None:
    model = _model(m)
    ctrl = _controller(model)
    step = _runner(fmt, ctrl, tmp_path)
    lo, hi = (np.asarray(b, dtype=np.float64) for b in ctrl.u_bounds)
    n = model.n
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.5, 0.5, size=(5, n))
    q = rng.uniform(-0.1, 0.1, size=(5,) if m == 1 else (5, m))
    x[1, 0] = np.nan
    x[2, n - 1] = np.inf
    q[3] = np.nan
    u, q_next, x_out, u_out, sat = step(x, q)
    good = [0, 4]
    want = step(x[good], q[good])
    for got, ref in zip((u, q_next, x_out, u_out, sat), want, strict=True):
        np.testing.assert_array_equal(got[good], ref)  # the other loops are untouched
    bad = [1, 2, 3]
    assert np.isfinite(u).all() and np.isfinite(q_next).all()
    safe = np.minimum(np.maximum(0.0, lo), hi)
    assert m > 1 or safe == 0.5  # one input: 0 is below the bound, so the bound nearest to it
    np.testing.assert_allclose(u[bad], np.broadcast_to(safe, u[bad].shape), rtol=1e-7)
    np.testing.assert_allclose(q_next[[1, 2]], q[[1, 2]], rtol=1e-6)  # kept, not advanced
    np.testing.assert_array_equal(q_next[3], np.zeros_like(q_next[3]))  # a NaN q becomes 0
    assert u_out[bad].all() and sat[bad].all()
    assert x_out[1, 0] and x_out[2, n - 1]
    assert not x_out[1, 1:].any() and not x_out[3].any()  # the finite states inside the box


@pytest.mark.parametrize("m", [1, 2])
def test_torchscript_takes_a_float64_integrator(tmp_path: Path, m: int) -> None:
    """The caller's float64 q (numpy's default) runs, as a float32 one does."""
    model = _model(m)
    path = export_controller(_controller(model), "torchscript", tmp_path / "ctrl.pt")
    scripted = torch.jit.load(str(path))
    x = torch.zeros(3, model.n, dtype=torch.float64)
    q = torch.zeros((3,) if m == 1 else (3, m), dtype=torch.float64)
    with torch.no_grad():
        u64 = scripted(x, q)[0]
        u32 = scripted(x.float(), q.float())[0]
    torch.testing.assert_close(u64.double(), u32.double())


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("m", [1, 2])
def test_a_magnitude_float32_cannot_hold_is_faulty_in_every_format(
    tmp_path: Path, m: int, dtype: str
) -> None:
    """Issue 25, defect 11: |x| from 2^128 - 2^103 (float32 rounds it to infinity) up to
    float64's range is a faulty sample in every format, float32 or float64, as is the q of
    such a size; so is a state whose law overflows float32, and the formats agree on it."""
    model = _model(m, dtype)
    limit = (-1.0, 2.0) if m == 1 else ((-1.0, -3.0), (2.0, -1.0))  # 0 is inside: a safe u
    ctrl = _controller(model, limit)  # of 0 differs from a saturated one
    safe = np.minimum(np.maximum(0.0, limit[0]), limit[1])
    n = model.n
    huge = [FLOAT32_OVERFLOW, 1e39, -1e300, 1.7e308]
    x = np.zeros((len(huge) + 3, n))
    for k, value in enumerate(huge):
        x[k, k % n] = value
    x[-3, 0] = 1e20  # fits float32, but beta v (~|x|^2) does not: the law overflows
    x[-1, 0] = 1e3  # far outside the box, a law that fits: saturated, not faulty
    q = np.full((len(x),) if m == 1 else (len(x), m), 0.05)
    q[-2] = 1e39  # an integrator float32 cannot hold
    answers = {}
    for fmt in FORMATS:
        u, q_next, x_out, u_out, sat = answers[fmt] = _runner(fmt, ctrl, tmp_path)(x, q)
        faulty = slice(0, len(x) - 1)
        np.testing.assert_allclose(u[faulty], np.broadcast_to(safe, u[faulty].shape), err_msg=fmt)
        assert u_out[faulty].all() and sat[faulty].all(), fmt
        np.testing.assert_allclose(q_next[: len(huge)], q[: len(huge)], rtol=1e-6, err_msg=fmt)
        np.testing.assert_array_equal(q_next[-2], np.zeros_like(q_next[-2]), err_msg=fmt)
        assert x_out[np.arange(len(huge)), np.arange(len(huge)) % n].all(), fmt
        assert not np.allclose(u[-1], safe) and sat[-1].any(), fmt  # saturated, not faulty
    for fmt in FORMATS[1:]:  # the sample that is not faulty: the same u in every format
        np.testing.assert_allclose(answers[fmt][0][-1], answers["numpy"][0][-1], err_msg=fmt)


def test_the_numpy_controllers_call_refuses_a_state_float32_cannot_hold(tmp_path: Path) -> None:
    ctrl = _controller(_model(1))
    runner = NumpyController.load(export_controller(ctrl, "numpy", tmp_path / "c.npz"))
    x = np.zeros((2, 3))
    assert np.isfinite(runner(x)).all()
    x[1, 2] = 1e39
    with pytest.raises(ValueError, match="float32's range"):
        runner(x)
