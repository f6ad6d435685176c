"""Contract tests of FLNet, parametrised over model variants (n = 1..4, blocks = 1..3)."""

from __future__ import annotations

import json
from dataclasses import asdict

import control
import numpy as np
import pytest
import torch

from flinn.errors import ArgumentError, ConfigError, DataError, FlinnError
from flinn.losses import eps3_from_inputs, flinn_loss
from flinn.models import FLNet, ModelConfig

torch.set_num_threads(1)

VARIANTS = [(n, blocks) for n in (1, 2, 3, 4) for blocks in (1, 2, 3)]
DT = {1: 0.01, 2: 1e-3, 3: 5e-3, 4: 5e-3}
SMALL = dict(alpha_hidden=(16, 16), beta_hidden=(16, 16), coupling_hidden=(16, 16))


def make_model(n: int, blocks: int, dtype: str = "float64", seed: int = 0) -> FLNet:
    """A small model with non-trivial normalisers and (A, B), W away from the identity."""
    torch.manual_seed(seed)
    model = FLNet(n, DT[n], ModelConfig(blocks=blocks, dtype=dtype, **SMALL))
    gen = torch.Generator().manual_seed(seed + 100)
    scales = torch.tensor([0.5, 70.0, 3.0, 10.0][:n], dtype=torch.float64)
    x = 1.0 + scales * torch.randn(200, n, generator=gen, dtype=torch.float64)
    u = 0.5 + 2.0 * torch.randn(200, generator=gen, dtype=torch.float64)
    model.from_data_statistics(x, u)
    with torch.no_grad():
        model.linear.delta_a.normal_(generator=gen)
        model.linear.delta_b.normal_(0.0, 0.1, generator=gen)
        model.inn.linear.lower.normal_(0.0, 0.5, generator=gen)
        model.inn.linear.upper.normal_(0.0, 0.5, generator=gen)
        model.inn.linear.log_diag.normal_(0.0, 0.5, generator=gen)
    return model


def windows(model: FLNet, batch: int, m: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    dtype = model.linear.delta_a.dtype
    x = model.x_norm.mean + model.x_norm.std * torch.randn(
        batch, m + 1, model.n, generator=gen, dtype=dtype
    )
    u = model.u_norm.mean + model.u_norm.std * torch.randn(batch, m + 1, generator=gen, dtype=dtype)
    return x, u


def predict_loop(model: FLNet, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Algorithm 1 exactly as printed: the reference for the fast prediction."""
    a, b = model.A, model.B
    z = model.phi(x[:, 0])
    out = []
    for k in range(x.shape[1] - 1):
        v = model.input_to_v(x[:, k], u[:, k])
        z = z @ a.T + v[:, None] * b[:, 0]
        out.append(model.phi_inverse(z))
    return torch.stack(out, dim=1)


@pytest.mark.parametrize(("n", "blocks"), VARIANTS)
def test_phi_round_trip(n: int, blocks: int) -> None:
    """Round-trip error per unit of state scale, relative to the point's size.

    Observed: float64 <= ~5e-15; float32 <= ~1e-6 inside the domain, and up to ~1e-5 at 10x
    the normalisation scale, where intermediate |z| reaches ~150 (the s/t networks grow
    linearly) and float32 rounding is amplified accordingly.
    """
    tolerances = {("float64", 1.0): 1e-12, ("float64", 10.0): 1e-12}
    tolerances |= {("float32", 1.0): 2e-6, ("float32", 10.0): 3e-5}
    for dtype in ("float64", "float32"):
        model = make_model(n, blocks, dtype)
        gen = torch.Generator().manual_seed(2)
        for spread in (1.0, 10.0):  # inside, and far outside, the training domain
            tol = tolerances[dtype, spread]
            x_tilde = spread * torch.randn(64, n, generator=gen, dtype=torch.float64)
            x = (model.x_norm.mean + model.x_norm.std * x_tilde.to(model.x_norm.std)).detach()
            with torch.no_grad():
                back = model.phi_inverse(model.phi(x))
            # Error in units of each state's scale, relative to the point's magnitude.
            err = ((back - x) / model.x_norm.std).abs().max(dim=-1).values
            size = 1.0 + x_tilde.abs().max(dim=-1).values.to(err)
            assert float((err / size).max()) < tol, (dtype, spread)


@pytest.mark.parametrize(("n", "blocks"), VARIANTS)
def test_jacobian_of_inverse_is_inverse_of_jacobian(n: int, blocks: int) -> None:
    model = make_model(n, blocks)
    x = (model.x_norm.mean + model.x_norm.std * torch.randn(n, dtype=torch.float64)).detach()
    jac = torch.autograd.functional.jacobian(model.phi, x)
    with torch.no_grad():
        z = model.phi(x)
    jac_inv = torch.autograd.functional.jacobian(model.phi_inverse, z)
    eye = torch.eye(n, dtype=torch.float64)
    assert torch.allclose(jac_inv @ jac, eye, rtol=0, atol=1e-10)
    assert torch.allclose(jac_inv, torch.linalg.inv(jac), rtol=1e-9, atol=1e-12)


# Every variant at m = 1 and 7; the long window with blocks 1 and 3 only (time).
PREDICT_CASES = [(n, b, m) for n, b in VARIANTS for m in (1, 7, 50) if m < 50 or b != 2]


@pytest.mark.parametrize(("n", "blocks", "m"), PREDICT_CASES)
def test_fast_prediction_equals_loop(n: int, blocks: int, m: int) -> None:
    model = make_model(n, blocks)
    x, u = windows(model, batch=3, m=m)
    fast = model.predict(x, u)
    loop = predict_loop(model, x, u)
    assert fast.shape == (3, m, n)
    scale = float(loop.detach().abs().max())
    assert float((fast - loop).detach().abs().max()) <= 1e-9 * scale
    weights = torch.randn(
        fast.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(3)
    )
    params = [p for p in model.parameters() if p.numel()]
    g_fast = torch.autograd.grad((fast * weights).sum(), params)
    g_loop = torch.autograd.grad((loop * weights).sum(), params)
    for (name, _), gf, gl in zip(
        [(k, p) for k, p in model.named_parameters() if p.numel()], g_fast, g_loop, strict=True
    ):
        gscale = float(gl.abs().max()) + 1e-300  # grads carry no graph here
        assert float((gf - gl).abs().max()) <= 1e-9 * gscale, name


@pytest.mark.parametrize(("n", "blocks"), VARIANTS)
def test_gradients_reach_every_parameter(n: int, blocks: int) -> None:
    model = make_model(n, blocks)
    x, u = windows(model, batch=4, m=5)
    terms = flinn_loss(model, x, u, eps3=eps3_from_inputs(model, u))
    terms.total.backward()
    for name, p in model.named_parameters():
        if p.numel() == 0:  # InvertibleLinear's strictly triangular parts for n = 1
            continue
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert float(p.grad.abs().max()) > 0.0, name


@pytest.mark.parametrize(("n", "blocks"), [(1, 1), (2, 3), (4, 2)])
def test_save_and_rebuild(n: int, blocks: int) -> None:
    model = make_model(n, blocks, dtype="float32")
    spec = json.loads(json.dumps({"n": model.n, "dt": model.dt, "config": asdict(model.config)}))
    rebuilt = FLNet(spec["n"], spec["dt"], ModelConfig.from_dict(spec["config"]))
    rebuilt.load_state_dict(model.state_dict())
    assert rebuilt.config == model.config
    x, u = windows(model, batch=2, m=6)
    with torch.no_grad():
        assert torch.equal(rebuilt.predict(x, u), model.predict(x, u))
    assert torch.equal(rebuilt.x_norm.std, model.x_norm.std)


def test_beta_is_bounded_away_from_zero() -> None:
    model = make_model(3, 1)
    eps1, std_u = model.config.eps1, float(model.u_norm.std[0])
    x = model.x_norm.mean + 10.0 * model.x_norm.std * torch.randn(500, 3, dtype=torch.float64)
    with torch.no_grad():
        model.beta_net.net[-1].bias.fill_(0.0)  # raw outputs straddle zero
        assert float(model.beta(x).abs().min()) >= eps1 * std_u * (1 - 1e-12)
        last = model.beta_net.net[-1]
        last.weight.zero_()  # raw output exactly 0: sgn(0) must not give beta = 0
        assert torch.equal(model.beta(x), torch.full((500,), eps1 * std_u, dtype=torch.float64))
        last.bias.fill_(-1e-9)
        assert torch.equal(model.beta(x), torch.full((500,), -eps1 * std_u, dtype=torch.float64))
    # With the default (identity) input normaliser the floor is eps1 itself.
    plain = FLNet(2, 0.01, ModelConfig(dtype="float64", **SMALL))
    with torch.no_grad():
        plain.beta_net.net[-1].weight.zero_()
        plain.beta_net.net[-1].bias.zero_()
        assert float(plain.beta(torch.randn(7, 2)).abs().min()) == plain.config.eps1


def test_input_transformation_round_trip() -> None:
    model = make_model(2, 1)
    x, u = windows(model, batch=10, m=1)
    with torch.no_grad():
        v = model.input_to_v(x[:, 0], u[:, 0])
        assert torch.allclose(model.v_to_input(x[:, 0], v), u[:, 0], rtol=1e-12, atol=1e-12)
        expected = (u[:, 0] - model.alpha(x[:, 0])) / model.beta(x[:, 0])
        assert torch.allclose(v, expected, rtol=1e-12, atol=1e-12)


def test_state_space() -> None:
    model = make_model(3, 1)
    sys_d = model.state_space()
    assert isinstance(sys_d, control.StateSpace)
    assert sys_d.dt == DT[3]
    np.testing.assert_allclose(sys_d.A, model.A.detach().numpy(), rtol=0, atol=1e-15)
    np.testing.assert_allclose(sys_d.B, model.B.detach().numpy(), rtol=0, atol=1e-15)
    assert sys_d.C.shape == (3, 3) and sys_d.D.shape == (3, 1)


def test_float32_default_and_input_casting() -> None:
    model = FLNet(2, 1e-3, ModelConfig(**SMALL))
    assert all(p.dtype == torch.float32 for p in model.parameters())
    x = torch.randn(2, 4, 2, dtype=torch.float64)
    u = torch.randn(2, 4, dtype=torch.float64)
    assert model.predict(x, u).dtype == torch.float32


def test_user_errors() -> None:
    model = FLNet(2, 1e-3, ModelConfig(**SMALL))
    with pytest.raises(DataError, match="x must have shape"):
        model.predict(torch.zeros(2, 4, 3), torch.zeros(2, 4))
    with pytest.raises(DataError, match="m >= 1"):
        model.predict(torch.zeros(2, 1, 2), torch.zeros(2, 1))
    with pytest.raises(DataError, match="u must have shape"):
        model.predict(torch.zeros(2, 4, 2), torch.zeros(2, 3))
    with pytest.raises(FlinnError, match="ModelConfig.blocks"):
        ModelConfig(blocks=0)
    with pytest.raises(FlinnError, match="ModelConfig.dtype"):
        ModelConfig(dtype="float16")
    with pytest.raises(FlinnError, match="ModelConfig.alpha_hidden"):
        ModelConfig(alpha_hidden=(0,))
    with pytest.raises(FlinnError, match="no field"):
        ModelConfig.from_dict({"width": 3})
    with pytest.raises(FlinnError, match="dt"):
        FLNet(2, -1.0)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"blocks": True}, "ModelConfig.blocks"),  # bool is an int subclass in Python
        ({"blocks": 2.0}, "ModelConfig.blocks"),
        ({"s_bound": True}, "ModelConfig.s_bound"),
        ({"eps1": "0.1"}, "ModelConfig.eps1"),
        ({"rate_scale": float("nan")}, "ModelConfig.rate_scale"),
        ({"dtype": ["float32"]}, "ModelConfig.dtype"),  # unhashable: was a TypeError
        ({"input_form": {"a": 1}}, "ModelConfig.input_form"),
        ({"coupling_hidden": "64"}, "ModelConfig.coupling_hidden"),
        ({"beta_hidden": 64}, "ModelConfig.beta_hidden"),
        ({"alpha_hidden": [8, True]}, "ModelConfig.alpha_hidden"),
    ],
)
def test_model_config_rejects_wrong_types(fields: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        ModelConfig.from_dict(fields)
    assert "\n" not in str(info.value)


def test_model_config_from_a_non_mapping_and_bad_model_arguments() -> None:
    with pytest.raises(ConfigError, match="table of fields"):
        ModelConfig.from_dict([("blocks", 2)])  # type: ignore[arg-type]
    with pytest.raises(ArgumentError, match="n must be"):
        FLNet(True, 1e-3)  # type: ignore[arg-type]
    with pytest.raises(ArgumentError, match="dt must be"):
        FLNet(2, True)  # type: ignore[arg-type]


def test_predict_takes_numpy_arrays_as_the_same_tensors() -> None:
    model = FLNet(2, 0.01, ModelConfig(alpha_hidden=(4,), beta_hidden=(4,), coupling_hidden=(4,)))
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(3, 6, 2)), rng.normal(size=(3, 6))
    with torch.no_grad():
        got = model.predict(x, u)
        want = model.predict(torch.tensor(x), torch.tensor(u))
    torch.testing.assert_close(got, want, rtol=0, atol=0)
    with pytest.raises(DataError, match="x must be a torch tensor or a numpy array, got str"):
        model.predict("x", u)
