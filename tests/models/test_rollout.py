"""The blocked scan of the linear recurrence against the single-block closed form (float64)."""

from __future__ import annotations

import pytest
import torch

from flinn.errors import ArgumentError
from flinn.models import DiscreteLinearModel, FLNet, ModelConfig
from flinn.models.linear import CLOSED_FORM_MAX_STEPS, block_length

torch.set_num_threads(1)


def linear_model(n: int, seed: int = 0) -> DiscreteLinearModel:
    """A float64 pair (A, B) well away from the chain (complex and damped poles)."""
    gen = torch.Generator().manual_seed(seed)
    model = DiscreteLinearModel(n, 0.01).double()
    with torch.no_grad():
        model.delta_a.normal_(0.0, 0.5, generator=gen)
        model.delta_b.normal_(0.0, 0.3, generator=gen)
    return model


def inputs(batch: int, n: int, m: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    z0 = torch.randn(batch, n, generator=gen, dtype=torch.float64)
    v = torch.randn(batch, m, generator=gen, dtype=torch.float64)
    return z0, v


def loop(model: DiscreteLinearModel, z0: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``z[k+1] = A z[k] + B v[k]``, one step at a time."""
    out, z = [], z0
    for k in range(v.shape[1]):
        z = model.step(z, v[:, k])
        out.append(z)
    return torch.stack(out, dim=1)


@pytest.mark.parametrize("n", [1, 2, 4])
@pytest.mark.parametrize("block", [1, 3, 16, 37, 99, 100, 500])
def test_blocked_equals_closed_form(n: int, block: int) -> None:
    model = linear_model(n)
    z0, v = inputs(3, n, 100)
    closed = model.response(z0, v, block=100)
    blocked = model.response(z0, v, block=block)
    assert blocked.shape == (3, 100, n)
    scale = float(closed.detach().abs().max())
    assert float((blocked - closed).detach().abs().max()) <= 1e-10 * scale
    reference = loop(model, z0, v)
    assert float((blocked - reference).detach().abs().max()) <= 1e-10 * scale


@pytest.mark.parametrize("block", [4, 7])
def test_blocked_gradients_equal_closed_form(block: int) -> None:
    model = linear_model(3, seed=2)
    z0, v = inputs(2, 3, 30, seed=3)
    z0.requires_grad_(True)
    v.requires_grad_(True)
    weights = torch.randn(2, 30, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    wrt = [z0, v, model.delta_a, model.delta_b]
    closed = torch.autograd.grad((model.response(z0, v, block=30) * weights).sum(), wrt)
    blocked = torch.autograd.grad((model.response(z0, v, block=block) * weights).sum(), wrt)
    for name, gc, gb in zip(("z0", "v", "delta_a", "delta_b"), closed, blocked, strict=True):
        assert float((gc - gb).abs().max()) <= 1e-10 * float(gc.abs().max()), name


class _Response(torch.nn.Module):
    """``model.response(z0, v, block)`` as a module, for ``torch.func.functional_call``."""

    def __init__(self, model: DiscreteLinearModel, block: int) -> None:
        super().__init__()
        self.model, self.block = model, block

    def forward(self, z0: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return self.model.response(z0, v, self.block)


def test_blocked_gradcheck() -> None:
    model = linear_model(2, seed=5)
    z0, v = inputs(1, 2, 11, seed=6)
    wrapped = _Response(model, block=4)
    assert torch.autograd.gradcheck(wrapped, (z0.requires_grad_(), v.requires_grad_()))

    def of_params(delta_a: torch.Tensor, delta_b: torch.Tensor) -> torch.Tensor:
        params = {"model.delta_a": delta_a, "model.delta_b": delta_b}
        return torch.func.functional_call(wrapped, params, (z0.detach(), v.detach()))

    start = (model.delta_a.detach().clone(), model.delta_b.detach().clone())
    assert torch.autograd.gradcheck(of_params, tuple(p.requires_grad_() for p in start))


def test_block_length_choice() -> None:
    # Training windows keep the closed form; long horizons get blocks of about sqrt(m).
    for m in (1, 10, 100, CLOSED_FORM_MAX_STEPS):
        assert block_length(m) == m
    assert block_length(CLOSED_FORM_MAX_STEPS + 1) == 64
    assert block_length(2000) == 64
    assert block_length(60_000) == 245
    assert block_length(10**7) == 256


@pytest.mark.parametrize("block", [0, -1, 2.5, True])
def test_bad_block_is_an_argument_error(block: object) -> None:
    model = linear_model(2)
    z0, v = inputs(1, 2, 5)
    with pytest.raises(ArgumentError, match="block"):
        model.response(z0, v, block=block)


def test_flnet_long_rollout_uses_blocks_and_matches_closed_form() -> None:
    small = dict(alpha_hidden=(8,), beta_hidden=(8,), coupling_hidden=(8,), dtype="float64")
    torch.manual_seed(0)
    model = FLNet(2, 1e-3, ModelConfig(**small))
    with torch.no_grad():
        model.linear.delta_a.normal_(0.0, 0.05, generator=torch.Generator().manual_seed(1))
    m = 3 * CLOSED_FORM_MAX_STEPS + 5
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(2, m + 1, 2, generator=gen, dtype=torch.float64)
    u = torch.randn(2, m + 1, generator=gen, dtype=torch.float64)
    auto = model.rollout(x, u)
    closed = model.rollout(x, u, block=m)
    for a, c in ((auto.z, closed.z), (auto.x_hat, closed.x_hat)):
        assert float((a - c).detach().abs().max()) <= 1e-10 * float(c.detach().abs().max())


def test_checkpoint_saved_before_blocked_prediction_predicts_the_same() -> None:
    # Saved, with its predictions, by the code before the blocked scan (commit f626d2a): the
    # training-window horizon (closed form, unchanged) must match to a few float64 ulps (the
    # same code, but matmul kernels round differently on other CPUs: 2e-15 seen on one), the
    # long one (now blocked) to float64 rounding.
    from pathlib import Path

    import numpy as np

    from flinn.training.checkpoint import load_checkpoint

    data = Path(__file__).parent / "data"
    model = load_checkpoint(data / "flnet_f626d2a.safetensors").model
    saved = np.load(data / "flnet_f626d2a_predictions.npz")
    with torch.no_grad():
        for m in (10, 700):
            x, u = (torch.from_numpy(saved[f"{k}{m}"]) for k in ("x", "u"))
            x_hat = model.predict(x, u).numpy()
            expected = saved[f"x_hat{m}"]
            if m <= CLOSED_FORM_MAX_STEPS:
                np.testing.assert_allclose(x_hat, expected, rtol=1e-14, atol=1e-14)
            else:
                np.testing.assert_allclose(x_hat, expected, rtol=1e-11, atol=1e-12)
