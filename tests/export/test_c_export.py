"""The C export: compiled, it runs the Python controller's law (float64 to 1e-10, float32 to
1e-5), flags included, and it refuses what it cannot write."""

from __future__ import annotations

import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from flinn import FLNet  # the model flinn hands out: the network with .controller
from flinn.errors import FlinnError
from flinn.export import CController, compile_controller, export_controller, export_model_parts
from flinn.export.c_build import find_compiler
from flinn.feedback import poles_from_continuous
from flinn.models import ModelConfig

torch.set_num_threads(1)
ModelFactory = Callable[..., FLNet]
ControllerFactory = Callable[..., Any]
needs_cc = pytest.mark.skipif(
    not any(shutil.which(c) for c in ("cc", "gcc", "clang")), reason="no C compiler on PATH"
)


def _states(model: FLNet, count: int, seed: int, widen: float = 1.0) -> np.ndarray:
    lo, hi = model.x_min.double().numpy(), model.x_max.double().numpy()
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * widen
    return np.random.default_rng(seed).uniform(mid - half, mid + half, size=(count, 2))


def _compiled(ctrl, tmp_path: Path) -> CController:  # noqa: ANN001
    source = export_controller(ctrl, "c", tmp_path / "ctrl.c")
    return CController(compile_controller(source))


def _compare_loop(ctrl, runner: CController, x: np.ndarray, tol: float) -> None:  # noqa: ANN001
    """Five closed-loop calls: u, the integrator and every flag as the Python controller's."""
    ctrl.reset(len(x))
    q = np.zeros(len(x))
    for k in range(5):
        xk = x + 0.01 * k
        want = np.asarray(ctrl(xk))
        u, q, x_out, u_out, sat = runner.step(xk, q)
        np.testing.assert_allclose(u, want, rtol=tol, atol=tol)
        flags = ctrl.last_flags
        np.testing.assert_array_equal(x_out, flags.x_outside)
        np.testing.assert_array_equal(sat, flags.saturated)
        np.testing.assert_array_equal(u_out, flags.u_outside)


@needs_cc
def test_c_controller_matches_python_in_float64(
    tmp_path: Path, make_model: ModelFactory, make_controller: ControllerFactory
) -> None:
    model = make_model("float64")
    ctrl = make_controller(model, u_limit=0.9)  # about half the inputs clip: anti-windup runs
    runner = _compiled(ctrl, tmp_path)
    x = _states(model, 64, seed=3, widen=1.5)  # some states leave the training box
    _compare_loop(ctrl, runner, x, tol=1e-10)
    _, _, x_out, _, sat = runner.step(x, np.zeros(64))
    assert x_out.any() and not x_out.all() and sat.any() and not sat.all()


@needs_cc
@pytest.mark.parametrize("batch", [1, 1024])
def test_c_controller_matches_python_in_float32(
    tmp_path: Path, batch: int, make_model: ModelFactory, make_controller: ControllerFactory
) -> None:
    model = make_model()
    ctrl = make_controller(model)
    _compare_loop(ctrl, _compiled(ctrl, tmp_path), _states(model, batch, seed=batch), tol=1e-5)


@needs_cc
def test_gamma_form_and_one_state_models_export(
    tmp_path: Path, make_model: ModelFactory, make_controller: ControllerFactory
) -> None:
    model = make_model("float64", input_form="gamma-beta", blocks=2)
    ctrl = make_controller(model)
    _compare_loop(ctrl, _compiled(ctrl, tmp_path), _states(model, 16, seed=5), tol=1e-10)
    one = FLNet(1, 1e-2, ModelConfig(dtype="float64")).eval()
    with torch.no_grad():
        one.inn.blocks[0].constants.copy_(torch.tensor([0.3, -0.2]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ctrl1 = one.controller(poles=poles_from_continuous([-2.0], one.dt), u_limit=5.0)
    runner = _compiled(ctrl1, tmp_path / "one")
    x = np.linspace(-2.0, 2.0, 9)[:, None]
    ctrl1.reset(9)
    np.testing.assert_allclose(runner.step(x, np.zeros(9))[0], ctrl1(x), rtol=1e-10, atol=1e-10)


def test_c_export_refuses_model_parts(tmp_path: Path, make_model: ModelFactory) -> None:
    with pytest.raises(FlinnError, match="controllers only"):
        export_model_parts(make_model(), "c", tmp_path / "parts.c")
    assert not (tmp_path / "parts.c").exists()


def test_a_missing_compiler_is_one_clear_error() -> None:
    with pytest.raises(FlinnError, match="no C compiler"):
        find_compiler("no-such-compiler-flinn")


@needs_cc
def test_a_broken_source_is_one_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.c"
    bad.write_text("this is not C\n")
    with pytest.raises(FlinnError, match="compiling .* failed"):
        compile_controller(bad)


@needs_cc
@pytest.mark.filterwarnings("ignore:x_eq = .* outside:UserWarning")  # a tiny training box
def test_cli_export_writes_c_that_compiles_and_runs(
    tmp_path: Path, make_model: ModelFactory
) -> None:
    from flinn import cli
    from flinn.training import save_checkpoint

    model = make_model()
    save_checkpoint(tmp_path / "m.safetensors", model)
    out = tmp_path / "ctrl.c"
    argv = ["export", "--model", str(tmp_path / "m.safetensors"), "--format", "c"]
    assert cli.main([*argv, "--out", str(out), "--poles", "-3", "-4"]) == 0
    assert "void flinn_controller(" in out.read_text()
    runner = CController(compile_controller(out))
    u, q_next, *_ = runner.step(_states(model, 3, seed=1), np.zeros(3))
    assert u.shape == (3,) and np.isfinite(u).all() and np.isfinite(q_next).all()
