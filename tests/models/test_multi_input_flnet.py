"""FLNet with m >= 2 inputs: block-chain start, invertible beta, Algorithm 1 against a loop,
gradients, losses and checkpoints. The m = 1 numbers are pinned by
test_single_input_golden.py."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from flinn import FLNet  # the model flinn hands out: the network with .controller
from flinn.brunovsky import block_brunovsky_zoh, controllability_indices
from flinn.errors import ArgumentError, CheckpointError, ConfigError, DataError
from flinn.losses import LossWeights, eps3_from_inputs, flinn_loss, one_step_loss
from flinn.models import ModelConfig, default_indices
from flinn.models.linear import DiscreteLinearModel, kronecker_columns
from flinn.training.checkpoint import load_checkpoint, save_checkpoint

torch.set_num_threads(1)

SMALL = dict(alpha_hidden=(8,), beta_hidden=(8,), coupling_hidden=(8,))
# (n, m, indices): the arm-like (2, 2), MixedChains' (2, 1), an uneven 3-input split.
CASES = [(4, 2, None), (3, 2, (2, 1)), (3, 2, (1, 2)), (5, 3, (2, 2, 1))]


def make_model(
    n: int, m: int, indices=None, dtype: str = "float64", seed: int = 0, **extra
) -> FLNet:
    """A small model with fitted normalisers and every part away from its start."""
    torch.manual_seed(seed)
    config = ModelConfig(dtype=dtype, inputs=m, indices=indices, blocks=2, **SMALL, **extra)
    model = FLNet(n, 0.01, config)
    gen = torch.Generator().manual_seed(seed + 1)
    x = 1.0 + torch.tensor([0.5, 7.0, 3.0, 1.0, 2.0][:n]) * torch.randn(300, n, generator=gen)
    u = torch.tensor([2.0, 0.3, 5.0][:m]) * torch.randn(300, m, generator=gen) + 0.5
    model.from_data_statistics(x.double(), u.double())
    with torch.no_grad():
        model.linear.delta_a.normal_(0.0, 0.3, generator=gen)
        model.linear.delta_b.normal_(0.0, 0.1, generator=gen)
        model.inn.linear.lower.normal_(0.0, 0.5, generator=gen)
        model.beta_net.net[-1].weight.normal_(0.0, 0.5, generator=gen)
    return model


def windows(model: FLNet, batch: int, steps: int, seed: int = 2):
    gen = torch.Generator().manual_seed(seed)
    dtype = model.linear.delta_a.dtype
    x = model.x_norm.mean + model.x_norm.std * torch.randn(
        batch, steps + 1, model.n, generator=gen, dtype=dtype
    )
    u = model.u_norm.mean + model.u_norm.std * torch.randn(
        batch, steps + 1, model.m, generator=gen, dtype=dtype
    )
    return x, u


def predict_loop(model: FLNet, x: torch.Tensor, u: torch.Tensor):
    """Algorithm 1 step by step, with an explicit inverse of beta: the reference."""
    a, b = model.A, model.B
    z = model.phi(x[:, 0])
    states, vs = [], []
    for k in range(x.shape[1] - 1):
        beta = model.beta(x[:, k])  # (batch, m, m)
        w = (u[:, k] - model.alpha(x[:, k]))[..., None]
        v = (torch.linalg.inv(beta) @ w)[..., 0]
        z = z @ a.T + v @ b.T
        states.append(model.phi_inverse(z))
        vs.append(v)
    return torch.stack(states, dim=1), torch.stack(vs, dim=1)


# -- configuration ---------------------------------------------------------------------------


def test_default_indices_are_as_equal_as_possible_longer_first() -> None:
    assert default_indices(4, 2) == (2, 2)
    assert default_indices(3, 2) == (2, 1)
    assert default_indices(5, 3) == (2, 2, 1)
    assert default_indices(7, 3) == (3, 2, 2)
    assert default_indices(3, 1) == (3,)
    assert default_indices(2, 2) == (1, 1)
    with pytest.raises(ArgumentError, match="in \\[1, n = 2\\]"):
        default_indices(2, 3)


def test_model_config_validates_inputs_and_indices() -> None:
    assert ModelConfig(inputs=2, indices=[2, 1]).indices == (2, 1)  # JSON lists
    for bad, match in [
        (dict(inputs=0), "inputs must be an int >= 1"),
        (dict(inputs=True), "inputs must be an int >= 1"),
        (dict(inputs=2.0), "inputs must be an int >= 1"),
        (dict(inputs=2, indices=(2, 0)), "positive ints"),
        (dict(inputs=2, indices="21"), "positive ints"),
        (dict(inputs=2, indices=(3,)), "indices has 1 entries but inputs = 2"),
    ]:
        with pytest.raises(ConfigError, match=match):
            ModelConfig(**bad)
    with pytest.raises(ArgumentError, match="sum to 4, not to n = 3"):
        FLNet(3, 0.01, ModelConfig(inputs=2, indices=(2, 2)))
    with pytest.raises(ArgumentError, match="cannot have 3 inputs"):
        FLNet(2, 0.01, ModelConfig(inputs=3))


def test_single_input_config_is_stored_as_before() -> None:
    config = ModelConfig(**SMALL)
    old = dataclasses.asdict(config)
    del old["inputs"], old["indices"], old["outputs"], old["prior"], old["input_hold"]  # later
    assert config.to_dict() == old and list(config.to_dict()) == list(old)
    multi = ModelConfig(inputs=2, indices=(2, 1))
    assert multi.to_dict()["inputs"] == 2 and multi.to_dict()["indices"] == [2, 1]
    assert ModelConfig.from_dict(json.loads(json.dumps(multi.to_dict()))) == multi
    assert ModelConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


# -- the start: block chain, beta near diag(std_u) ---------------------------------------------


@pytest.mark.parametrize(("n", "m", "indices"), CASES)
def test_starts_at_the_block_chain(n: int, m: int, indices) -> None:
    torch.manual_seed(0)
    model = FLNet(n, 0.01, ModelConfig(dtype="float64", inputs=m, indices=indices, **SMALL))
    ks = indices if indices is not None else default_indices(n, m)
    assert model.indices == ks and model.m == m
    a0, b0 = block_brunovsky_zoh(ks, 0.01)
    np.testing.assert_allclose(model.A.detach().numpy(), a0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(model.B.detach().numpy(), b0, rtol=0, atol=1e-15)
    assert model.B.shape == (n, m)
    assert controllability_indices(model.A.detach().numpy(), model.B.detach().numpy()) == ks
    assert abs(float(model.linear.controllability_ratio().detach()) - 1.0) <= 1e-12
    x = torch.randn(20, n, dtype=torch.float64)
    assert model.alpha(x).shape == (20, m) and model.beta(x).shape == (20, m, m)
    # The diagonal of D starts near 1 and L, U near the identity: beta near I before fitting.
    beta = model.beta(x).detach()
    assert torch.linalg.det(beta).abs().min() > 0.1


def test_float32_block_chain_start() -> None:
    model = FLNet(4, 5e-3, ModelConfig(inputs=2, **SMALL))
    a0, b0 = block_brunovsky_zoh((2, 2), 5e-3)
    np.testing.assert_allclose(model.A.detach().double().numpy(), a0, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(model.B.detach().double().numpy(), b0, rtol=1e-6, atol=1e-12)
    assert abs(float(model.linear.controllability_ratio().detach()) - 1.0) <= 1e-5


# -- beta ------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_beta_is_invertible_and_v_inverts_u_for_random_parameters(seed: int) -> None:
    model = make_model(3, 3, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.beta_net.parameters():
            p.normal_(0.0, 2.0, generator=gen)
        for p in model.alpha_net.parameters():
            p.normal_(0.0, 2.0, generator=gen)
    x, u = windows(model, 64, 1, seed=seed)
    x, u = x[:, 0], u[:, 0]
    beta = model.beta(x).detach()
    det = torch.linalg.det(beta).abs()
    floor = model.config.eps1**3 * model.u_norm.std.prod()
    assert bool((det >= floor * (1 - 1e-12)).all())
    v = model.input_to_v(x, u).detach()
    # v = beta^-1 (u - alpha): beta v reproduces u - alpha, and v_to_input inverts it.
    # Round-off relative to the terms of beta v (beta may be far from well conditioned).
    residual = (beta @ v[..., None])[..., 0] - (u - model.alpha(x).detach())
    scale = (beta.abs() @ v.abs()[..., None])[..., 0] + u.abs()
    assert bool((residual.abs() <= 1e-12 * scale.max(-1, keepdim=True).values).all())
    back = model.v_to_input(x, v).detach()
    assert bool(((back - u).abs() <= 1e-12 * scale.max(-1, keepdim=True).values).all())


def test_gamma_beta_form_gives_v_gamma_at_zero_input() -> None:
    model = make_model(3, 2, input_form="gamma-beta")
    x = torch.randn(10, 3, dtype=torch.float64)
    gamma = model.alpha_net(model.x_norm(x)).detach()
    v = model.input_to_v(x, torch.zeros(10, 2, dtype=torch.float64)).detach()
    np.testing.assert_allclose(v.numpy(), gamma.numpy(), rtol=0, atol=1e-12)


# -- Algorithm 1 -------------------------------------------------------------------------------


@pytest.mark.parametrize(("n", "m", "indices"), CASES)
@pytest.mark.parametrize("block", [None, 1, 3, 4, 50])
@torch.no_grad()
def test_rollout_matches_the_step_by_step_loop(n: int, m: int, indices, block) -> None:
    model = make_model(n, m, indices)
    x, u = windows(model, 3, 9)
    r = model.rollout(x, u, block=block)
    assert r.x_hat.shape == (3, 9, n) and r.z.shape == (3, 10, n) and r.v.shape == (3, 9, m)
    x_loop, v_loop = predict_loop(model, x, u)
    tol = 1e-10 * float(x_loop.detach().abs().max())
    assert float((r.x_hat - x_loop).detach().abs().max()) <= tol
    assert float((r.v - v_loop).detach().abs().max()) <= 1e-10 * float(v_loop.abs().max())
    np.testing.assert_array_equal(model.predict(x, u, block).detach(), r.x_hat.detach())


def test_blocked_response_matches_the_loop_on_long_horizons() -> None:
    lin = DiscreteLinearModel(3, 0.01, rate_scale=50.0, indices=(2, 1))
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        lin.delta_a.normal_(0.0, 0.01, generator=gen)
        lin.delta_b.normal_(0.0, 0.01, generator=gen)
    lin.double()
    z0 = torch.randn(2, 3, generator=gen, dtype=torch.float64)
    v = torch.randn(2, 300, 2, generator=gen, dtype=torch.float64)
    z, states = z0, []
    with torch.no_grad():
        for k in range(300):
            z = lin.step(z, v[:, k])
            states.append(z)
        loop = torch.stack(states, dim=1)
        for block in (None, 7, 300):
            got = lin.response(z0, v, block)
            assert float((got - loop).abs().max()) <= 1e-9 * float(loop.abs().max())


class _Predict(torch.nn.Module):
    """FLNet has no forward: this one is its predict, for torch.func.functional_call."""

    def __init__(self, model: FLNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.model.predict(x, u)


def test_gradcheck_on_parameters() -> None:
    """Analytic gradients of the prediction w.r.t. (A, B)'s parameters and the gain and
    alpha networks' last layers against central differences (float64)."""
    model = make_model(3, 2, (2, 1))
    x, u = windows(model, 2, 4)
    names = [
        "linear.delta_a",
        "linear.delta_b",
        "beta_net.net.2.bias",
        "beta_net.net.2.weight",
        "alpha_net.net.2.bias",
    ]
    params = dict(model.named_parameters())
    values = tuple(params[name].detach().clone().requires_grad_(True) for name in names)
    wrapper = _Predict(model)

    def predicted(*p: torch.Tensor) -> torch.Tensor:
        overrides = {f"model.{name}": t for name, t in zip(names, p, strict=True)}
        return torch.func.functional_call(wrapper, overrides, (x, u), strict=False)

    assert torch.autograd.gradcheck(predicted, values, eps=1e-6, atol=1e-6, rtol=1e-5)


def test_gradcheck_through_inputs_and_states() -> None:
    model = make_model(3, 2, (2, 1))
    x, u = windows(model, 2, 3)
    x.requires_grad_(True)
    u.requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda x, u: model.rollout(x, u).x_hat, (x, u), eps=1e-6, atol=1e-6, rtol=1e-5
    )


def test_gradients_reach_every_parameter() -> None:
    model = make_model(4, 2)
    x, u = windows(model, 3, 6)
    loss = flinn_loss(
        model, x, u, eps3=0.1 * eps3_from_inputs(model, u), weights=LossWeights(a5=0.01)
    )
    loss.total.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and bool(torch.isfinite(p.grad).all()), name
        assert float(p.grad.abs().max()) > 0, name


# -- losses ------------------------------------------------------------------------------------


@torch.no_grad()
def test_losses_accept_a_trailing_input_axis() -> None:
    model = make_model(3, 2, (2, 1))
    x, u = windows(model, 4, 8)
    eps3 = eps3_from_inputs(model, u)
    u_tilde = (u - model.u_norm.mean) / model.u_norm.std
    assert eps3 == pytest.approx(1.1 * float(u_tilde.abs().max()), rel=1e-12)
    terms = flinn_loss(model, x, u, eps3=eps3, weights=LossWeights(a5=0.5))
    r = model.rollout(x, u)
    assert float(terms.l1) == pytest.approx(
        float(((r.x_hat - x[:, 1:]) ** 2).sum(-1).mean()), rel=1e-12
    )
    expected_l3 = torch.where(r.v.abs() > eps3, r.v.abs(), torch.full_like(r.v, eps3)).mean()
    assert float(terms.l3) == pytest.approx(float(expected_l3), rel=1e-12)
    assert float(terms.max_abs_v) == pytest.approx(float(r.v.abs().max()), rel=1e-12)
    ratio = float(model.linear.controllability_ratio())
    assert float(terms.controllability) == pytest.approx(ratio, rel=1e-12)
    assert float(terms.l2) == pytest.approx(1.0 / min(ratio, 1e-3), rel=1e-12)
    scale = torch.ones(3, dtype=torch.float64)
    l5 = one_step_loss(model, x, r.v, scale)
    # One step from the measured states, by hand.
    x_hat = model.phi_inverse(model.phi(x[:, :-1]) @ model.A.T + r.v @ model.B.T)
    rate = (x[:, 1:] - x[:, :-1]) / model.dt
    by_hand = (((x_hat - x[:, 1:]) / model.dt) ** 2 / (scale + rate**2)).sum(-1).mean()
    assert float(l5) == pytest.approx(float(by_hand), rel=1e-10)


@torch.no_grad()
def test_controllability_ratio_is_the_kronecker_determinant() -> None:
    lin = DiscreteLinearModel(3, 1e-3, rate_scale=100.0, indices=(2, 1)).double()
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        lin.delta_a.normal_(0.0, 0.005, generator=gen)
        lin.delta_b.normal_(0.0, 0.05, generator=gen)
    a, b = (t.detach().numpy() for t in lin.matrices())
    a0, b0 = block_brunovsky_zoh((2, 1), 1e-3)
    cols = kronecker_columns((2, 1))
    assert cols == [(0, 0), (1, 0), (0, 1)]

    def det(a: np.ndarray, b: np.ndarray) -> float:
        block = np.column_stack([np.linalg.matrix_power(a, j) @ b[:, q] for j, q in cols])
        return abs(np.linalg.det(block))

    expected = det(a, b) / det(a0, b0)
    assert float(lin.controllability_ratio()) == pytest.approx(expected, rel=1e-7)
    # Scale-free: the same continuous pair at another period gives nearly the same ratio.
    other = DiscreteLinearModel(3, 1e-4, rate_scale=100.0, indices=(2, 1)).double()
    other.load_state_dict(lin.state_dict())
    assert float(other.controllability_ratio()) == pytest.approx(
        float(lin.controllability_ratio()), rel=0.05
    )
    # Losing a column's independence drives it to 0.
    with torch.no_grad():
        lin.delta_b.zero_()
        lin.delta_b[:, 1] = -lin._e_n[:, 1] / lin.rate_scale  # b_2 = 0
    assert float(lin.controllability_ratio()) <= 1e-12


# -- checkpoints and shapes ----------------------------------------------------------------------


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    model = make_model(3, 2, (1, 2))
    x, u = windows(model, 2, 5)
    save_checkpoint(tmp_path / "m.safetensors", model)
    again = load_checkpoint(tmp_path / "m.safetensors").model
    assert again.config == model.config and again.m == 2 and again.indices == (1, 2)
    assert torch.equal(again.predict(x, u), model.predict(x, u))
    lo, hi = again.training_domain()[2:]
    assert lo.shape == hi.shape == (2,) and bool((lo < hi).all())


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"inputs": 10**12, "indices": None}, "1000000000000 inputs for 3 states"),
        ({"inputs": 4, "indices": None}, "4 inputs for 3 states"),
        ({"inputs": 4}, "indices has 2 entries but inputs = 4"),
        ({"indices": [2, 2]}, "do not sum to n = 3"),
        ({"indices": [10**9, 1]}, "do not sum to n = 3"),
        ({"indices": [1, 1, 1]}, "indices has 3 entries but inputs = 2"),
        ({"inputs": 3, "indices": None}, "does not match its model description|needs at least"),
        ({"inputs": 1, "indices": None}, "does not match its model description"),
        ({"inputs": "2"}, "inputs must be an int"),
    ],
)
def test_hostile_inputs_and_indices_are_refused(tmp_path: Path, edit, match) -> None:
    from safetensors.torch import load_file, save_file

    model = make_model(3, 2, (2, 1))
    path = save_checkpoint(tmp_path / "m.safetensors", model)
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as fh:
        metadata = fh.metadata()
    header = json.loads(metadata["header"])
    header["model_config"].update(edit)
    metadata["header"] = json.dumps(header)
    save_file(load_file(str(path)), str(path), metadata=metadata)
    with pytest.raises(CheckpointError, match=match) as info:
        load_checkpoint(path)
    assert "\n" not in str(info.value)


def test_shapes_are_checked() -> None:
    model = make_model(3, 2)
    x, u = windows(model, 2, 4)
    with pytest.raises(DataError, match=r"u must have shape \(2, 5, 2\)"):
        model.rollout(x, u[..., 0])
    with pytest.raises(DataError, match="u must have shape"):
        model.input_to_v(x, u[..., :1])
    with pytest.raises(DataError, match="u must have shape"):
        model.from_data_statistics(x, u[..., 0])
    with pytest.raises(ArgumentError, match="v must have shape"):
        model.linear.response(x[:, 0], u[..., 0])
    from flinn.feedback import MultiLinearizingController

    ctrl = model.controller()  # v = 0 through the model: u = alpha(x), (batch, m)
    assert isinstance(ctrl, MultiLinearizingController) and ctrl.K.shape == (2, 3)
    assert model.state_space().B.shape == (3, 2)
