"""A model with a prior exports its controller as ONNX and TorchScript, whose graphs carry the
prior's Lie derivatives as plain operations and agree with the Python controller at any
batch size; the formats that cannot carry them refuse in one line."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from flinn import FLNet  # the network flinn hands out: with .controller
from flinn.analytic import AnalyticLinearization
from flinn.errors import ArgumentError
from flinn.evaluation.peers.sindyc import AffineFeatures
from flinn.evaluation.peers.sindyc_control import IdentifiedSystem
from flinn.export import OnnxController, export_controller, export_model_parts
from flinn.export.plain_graph import plain_module
from flinn.feedback import poles_from_continuous
from flinn.models import ModelConfig
from flinn.systems import C1, C3, FunctionSystem

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")


def _prior_model(system, dt: float) -> FLNet:  # noqa: ANN001
    """A float32 model correcting the prior ``system`` (its uncertain model), every
    correction moved off zero so that each part of the law matters."""
    torch.manual_seed(0)
    config = ModelConfig(prior="nominal:test", coupling_hidden=(8,), alpha_hidden=(8,))
    model = FLNet(system.n, dt, config, prior=AnalyticLinearization(system))
    gen = torch.Generator().manual_seed(1)
    x = 0.5 * torch.randn(400, system.n, generator=gen)
    model.from_data_statistics(x, 3.0 * torch.randn(400, generator=gen))
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model.eval()


def _controller(model: FLNet):  # noqa: ANN202
    poles = poles_from_continuous([-3.0 - k for k in range(model.n)], model.dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the equilibrium may sit outside the small box
        return model.controller(poles=poles, u_limit=1e4)


def _agreement(ctrl, step, batch: int) -> float:  # noqa: ANN001
    """Largest error of ``step``'s inputs over three fed-back samples, relative to max |u|."""
    lo, hi = ctrl.model.x_min.double().numpy(), ctrl.model.x_max.double().numpy()
    x = np.random.default_rng(batch).uniform(lo, hi, size=(batch, ctrl.n))
    ctrl.reset(batch)
    q, worst = np.zeros(batch), 0.0
    for k in range(3):
        want = np.asarray(ctrl(x + 0.01 * k), dtype=np.float64)
        u, q, *_ = step(x + 0.01 * k, q)
        worst = max(worst, float(np.abs(np.asarray(u) - want).max() / np.abs(want).max()))
    return worst


def _identified() -> IdentifiedSystem:
    """A SINDYc model as ``--prior sindyc`` writes one, by hand: x1' = x2 - 0.25 x1^3,
    x2' = -0.1 x2 - 0.5 sin x1 + u, in the library [1, x1, x2, x1^3, sin/cos x1, sin/cos x2]."""
    features = AffineFeatures(
        powers_f=np.array([[0, 0], [1, 0], [0, 1], [3, 0]]),
        powers_g=np.array([[0, 0]]),
        fourier=1,
    )
    coef = np.zeros((2, 9))
    coef[0, 2], coef[0, 3] = 1.0, -0.25
    coef[1, 2], coef[1, 4], coef[1, 8] = -0.1, -0.5, 1.0
    return IdentifiedSystem(features, coef, 1, ([-2.0, -2.0], [2.0, 2.0]), (0,), ("x1", "x2"))


@pytest.mark.parametrize(
    "system", [C1().uncertain(), C3().uncertain(), _identified()], ids=["c1", "c3", "sindyc"]
)
def test_onnx_controller_of_a_prior_model_matches_python(tmp_path: Path, system) -> None:  # noqa: ANN001
    ctrl = _controller(_prior_model(system, 5e-3))
    runner = OnnxController(export_controller(ctrl, "onnx", tmp_path / "c.onnx"))
    for batch in (1, 37):  # neither is the traced batch: the graph's batch is free
        assert _agreement(ctrl, runner.step, batch) < 1e-5


def test_torchscript_controller_of_a_prior_model_matches_python(tmp_path: Path) -> None:
    ctrl = _controller(_prior_model(C1().uncertain(), 1e-3))
    scripted = torch.jit.load(str(export_controller(ctrl, "torchscript", tmp_path / "c.pt")))

    def step(x: np.ndarray, q: np.ndarray) -> list[np.ndarray]:
        with torch.no_grad():
            out = scripted(
                torch.tensor(x, dtype=torch.float32), torch.tensor(q, dtype=torch.float32)
            )
        return [o.numpy() for o in out]

    assert _agreement(ctrl, step, 5) < 1e-5


def test_the_formats_without_the_prior_refuse_in_one_line(tmp_path: Path) -> None:
    ctrl = _controller(_prior_model(C1().uncertain(), 1e-3))
    for fmt in ("numpy", "c"):
        with pytest.raises(ArgumentError, match=f"the {fmt} format cannot carry a prior") as err:
            export_controller(ctrl, fmt, tmp_path / "c.out")
        assert "\n" not in str(err.value) and "onnx or torchscript" in str(err.value)
    with pytest.raises(ArgumentError, match="Newton iteration"):
        export_model_parts(ctrl.model, "onnx", tmp_path / "m.onnx")
    assert not any(tmp_path.iterdir())  # nothing half-written


def _f_strided(x: torch.Tensor) -> torch.Tensor:
    return torch.stack([x[:, 1], -x[:, ::2].sum(dim=1)], dim=1)  # a step-2 slice


def _g(x: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.zeros_like(x[:, 0]), torch.ones_like(x[:, 0])], dim=1)


def _f_branching(x: torch.Tensor) -> torch.Tensor:
    damping = 0.5 if bool((x[:, 1] > 0).all()) else 0.25  # Python control flow on the state
    return torch.stack([x[:, 1], -damping * x[:, 1] - torch.sin(x[:, 0])], dim=1)


@pytest.mark.parametrize(
    ("f", "fmt", "message"),
    [
        (_f_strided, "onnx", "slices with a step"),
        (_f_branching, "torchscript", "could not be written out"),
    ],
    ids=["strided-slice", "branching"],
)
def test_a_prior_whose_graph_cannot_be_written_out_is_refused_in_one_line(
    tmp_path: Path,
    f,
    fmt: str,
    message: str,  # noqa: ANN001
) -> None:
    ctrl = _controller(_prior_model(FunctionSystem(f, _g, dim=2, name="hostile"), 1e-3))
    out = tmp_path / f"c.{fmt}"
    with pytest.raises(ArgumentError, match=message) as err:
        export_controller(ctrl, fmt, out)
    assert "\n" not in str(err.value)
    assert not out.exists()


def test_plain_module_writes_out_nested_autograd_and_in_place_fills() -> None:
    """The rewrites on their own: a module with a second derivative, an indexed fill and a
    slice, for a batch it was not traced with."""

    class Curvature(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
            with torch.enable_grad():
                x = x.detach().clone().requires_grad_(True)
                y = (torch.sin(x[:, 0]) * x[:, 1:].pow(3).sum(dim=1)).sum()
                (dx,) = torch.autograd.grad(y, x, create_graph=True)
                (ddx,) = torch.autograd.grad(dx[:, 0].sum(), x)
            out = torch.zeros_like(x)
            out[:, 1] = 2.0
            return dx.detach() + out, ddx

    module = Curvature()
    plain = plain_module(module, (torch.zeros(4, 3),))
    aten = {str(node.target) for node in plain.graph.nodes if str(node.target).startswith("aten.")}
    assert not any("backward" in n or "sym_size" in n or "scatter" in n for n in aten)
    x = torch.randn(11, 3, generator=torch.Generator().manual_seed(2))
    for got, want in zip(plain(x), module(x), strict=True):
        torch.testing.assert_close(got, want)
