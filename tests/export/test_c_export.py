"""The C export: compiled, it runs the Python controller's law (float64 to 1e-10, float32 to
1e-5), flags included, and it refuses what it cannot write."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from flinn.errors import FlinnError
from flinn.export import CController, compile_controller, export_controller, export_model_parts
from flinn.export.c_build import find_compiler
from flinn.feedback import poles_from_continuous
from flinn.generation import simulate_dataset
from flinn.models import FLNet, ModelConfig
from flinn.systems import C1

torch.set_num_threads(1)
needs_cc = pytest.mark.skipif(
    not any(shutil.which(c) for c in ("cc", "gcc", "clang")), reason="no C compiler on PATH"
)


def _model(dtype: str = "float32", **config: object) -> FLNet:
    data = simulate_dataset(C1(), trajectories=4, duration=0.2, rate=1000.0, seed=0)
    model = FLNet(2, data.dt, ModelConfig(dtype=dtype, **config))
    torch.manual_seed(0)
    with torch.no_grad():  # not the identity-like start: every part of the law matters
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    model.from_data_statistics(torch.tensor(data.x), torch.tensor(data.u))
    return model.eval()


def _controller(model: FLNet, u_limit: float = 50.0):  # noqa: ANN202
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # x_eq may lie outside the tiny training box
        return model.controller(
            poles=poles_from_continuous([-3.0, -4.0], model.dt), u_limit=u_limit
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
def test_c_controller_matches_python_in_float64(tmp_path: Path) -> None:
    model = _model("float64")
    ctrl = _controller(model, u_limit=0.9)  # about half the inputs clip: anti-windup runs
    runner = _compiled(ctrl, tmp_path)
    x = _states(model, 64, seed=3, widen=1.5)  # some states leave the training box
    _compare_loop(ctrl, runner, x, tol=1e-10)
    _, _, x_out, _, sat = runner.step(x, np.zeros(64))
    assert x_out.any() and not x_out.all() and sat.any() and not sat.all()


@needs_cc
@pytest.mark.parametrize("batch", [1, 1024])
def test_c_controller_matches_python_in_float32(tmp_path: Path, batch: int) -> None:
    model = _model()
    ctrl = _controller(model)
    _compare_loop(ctrl, _compiled(ctrl, tmp_path), _states(model, batch, seed=batch), tol=1e-5)


@needs_cc
def test_gamma_form_and_one_state_models_export(tmp_path: Path) -> None:
    model = _model("float64", input_form="gamma-beta", blocks=2)
    ctrl = _controller(model)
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


def test_c_export_refuses_model_parts(tmp_path: Path) -> None:
    with pytest.raises(FlinnError, match="controllers only"):
        export_model_parts(_model(), "c", tmp_path / "parts.c")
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
def test_cli_export_writes_c_that_compiles_and_runs(tmp_path: Path) -> None:
    from flinn import cli
    from flinn.training import save_checkpoint

    model = _model()
    save_checkpoint(tmp_path / "m.safetensors", model)
    out = tmp_path / "ctrl.c"
    argv = ["export", "--model", str(tmp_path / "m.safetensors"), "--format", "c"]
    assert cli.main([*argv, "--out", str(out), "--poles", "-3", "-4"]) == 0
    assert "void flinn_controller(" in out.read_text()
    runner = CController(compile_controller(out))
    u, q_next, *_ = runner.step(_states(model, 3, seed=1), np.zeros(3))
    assert u.shape == (3,) and np.isfinite(u).all() and np.isfinite(q_next).all()
