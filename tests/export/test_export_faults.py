"""A faulty sample (NaN or infinite x or q) in every export format: the safe input
``clip(0, lo, hi)``, the integrator kept (0 where q itself is bad), every flag raised; the
other samples of the batch exactly as without it."""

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
                return scripted(torch.tensor(x).float(), torch.tensor(q).float())

    return lambda x, q: [np.asarray(r, dtype=np.float64) for r in step(x, q)]


def _model(m: int) -> FLNet:
    config = ModelConfig(alpha_hidden=(8,), beta_hidden=(8,), coupling_hidden=(8,), inputs=m)
    torch.manual_seed(0)
    model = FLNet(3 if m == 1 else 4, 0.01, config)
    rng = np.random.default_rng(0)
    x = torch.tensor(rng.uniform(-1.0, 1.0, size=(100, model.n)))
    u = torch.tensor(rng.normal(size=(100, m)) if m > 1 else rng.normal(size=100))
    return model.from_data_statistics(x, u).eval()


def _controller(model: FLNet) -> Any:
    poles = [-1.0, -1.5, -2.0, -2.5, -3.0, -3.5][: model.n]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        limit = (0.5, 2.0) if model.m == 1 else ((0.5, -3.0), (2.0, -1.0))  # (lo, hi)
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
