"""Golden test: today's single-input (m = 1) behaviour, files byte for byte, numbers to the ulp.

The fixtures in ``tests/fixtures/golden_c1/`` were written by this module's
:func:`write_fixtures` (``python tests/models/test_single_input_golden.py``) *before* the
multi-input extension of issue 10 touched any code: a small seeded C1 model per variant
(float64, float32, and float64 with the gamma-beta input form), its normalisers fitted on a
few simulated C1 trajectories, saved with ``save_checkpoint``; the data as dense and ragged
.npz and .csv; and the model's outputs on fixed windows (prediction, rollout v and z, alpha,
beta, phi, A, B, the loss terms with a5 = 0 and a5 = 0.01 and their gradients).

The tests reload the checkpoints and data files and require the same numbers, the same
checkpoint (header, and tensors) from a freshly built model, the same CSV bytes and the same
.npz members. Files are compared byte for byte; computed numbers to a few ulps
(:func:`assert_same_numbers`), because the same code rounds differently on another CPU
(matmul and reduction kernels differ by SIMD width: 2e-15 seen between two machines).
Never regenerate the fixtures to make a change pass:
a difference here is a change in the m = 1 numbers or files.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from flinn.data import Dataset
from flinn.losses import LossWeights, eps3_from_inputs, flinn_loss, increment_scale
from flinn.models import FLNet, ModelConfig
from flinn.training.checkpoint import load_checkpoint, save_checkpoint

torch.set_num_threads(1)

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "golden_c1"
DT = 1e-3
SMALL = dict(alpha_hidden=(8, 8), beta_hidden=(8, 8), coupling_hidden=(8, 8), blocks=2)
VARIANTS = {
    "f64": dict(dtype="float64"),
    "f32": dict(dtype="float32"),
    "f64_gamma": dict(dtype="float64", input_form="gamma-beta"),
}
WINDOW = 20  # steps per window (the closed form); the rollout also runs in blocks of 7


def simulated_data() -> Dataset:
    """Three 30 ms C1 trajectories at 1 kHz (seed 0)."""
    from flinn.generation import simulate_dataset
    from flinn.systems.paper import C1

    return simulate_dataset(C1(), trajectories=3, duration=0.03, rate=1.0 / DT, seed=0)


def ragged(dataset: Dataset) -> Dataset:
    """The same data cut to 20, 31 and 25 samples: a ragged dataset."""
    cuts = (20, 31, 25)
    trajs = dataset.trajectories()
    return Dataset(
        [t.x[:k] for t, k in zip(trajs, cuts, strict=True)],
        [t.u[:k] for t, k in zip(trajs, cuts, strict=True)],
        dt=dataset.dt,
        system=dataset.system,
        state_names=dataset.state_names,
        metadata=dataset.metadata,
    )


def build(variant: str, dataset: Dataset) -> FLNet:
    """The seeded model of ``variant`` with fitted normalisers and perturbed (A, B), W."""
    torch.manual_seed(0)
    model = FLNet(2, DT, ModelConfig(**SMALL, **VARIANTS[variant]))
    model.from_data_statistics(torch.tensor(dataset.x), torch.tensor(dataset.u))
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in (model.linear.delta_a, model.linear.delta_b):
            p.copy_(0.1 * torch.randn(p.shape, generator=gen, dtype=torch.float64))
        for p in (model.inn.linear.lower, model.inn.linear.upper, model.inn.linear.log_diag):
            p.copy_(0.3 * torch.randn(p.shape, generator=gen, dtype=torch.float64))
    return model


def outputs(model: FLNet, dataset: Dataset) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Every number the golden test compares: arrays, and the loss terms as floats."""
    x = torch.tensor(dataset.x[:, : WINDOW + 1])
    u = torch.tensor(dataset.u[:, : WINDOW + 1])
    arrays: dict[str, np.ndarray] = {}
    with torch.no_grad():
        arrays["predict"] = model.predict(x, u).numpy()
        blocked = model.rollout(x, u, block=7)
        for name in ("x_hat", "z", "v"):
            arrays[f"rollout_{name}"] = getattr(blocked, name).numpy()
        closed = model.rollout(x, u)
        arrays["rollout_z_closed"] = closed.z.numpy()
        arrays["rollout_v_closed"] = closed.v.numpy()
        arrays["alpha"] = model.alpha(x).numpy()
        arrays["beta"] = model.beta(x).numpy()
        arrays["input_to_v"] = model.input_to_v(x, u).numpy()
        arrays["v_to_input"] = model.v_to_input(x, u).numpy()
        arrays["phi"] = model.phi(x).numpy()
        arrays["phi_inverse"] = model.phi_inverse(model.phi(x)).numpy()
        arrays["A"] = model.A.numpy()
        arrays["B"] = model.B.numpy()
        arrays["gamma"] = model.linear.controllability_matrix().numpy()
        arrays["ratio"] = model.linear.controllability_ratio().numpy()
        arrays["det_A"] = model.linear.det_A().numpy()
    eps3 = eps3_from_inputs(model, torch.tensor(dataset.u))
    scale = increment_scale(torch.tensor(dataset.x), model.dt)
    terms: dict[str, float] = {"eps3": eps3}
    for label, a5 in (("a5_0", 0.0), ("a5_0.01", 0.01)):
        model.zero_grad()
        loss = flinn_loss(
            model, x, u, eps3=eps3, weights=LossWeights(a5=a5), step_scale=scale if a5 else None
        )
        loss.total.backward()
        for key, value in loss.as_floats().items():
            terms[f"{label}.{key}"] = value
        for name, p in model.named_parameters():
            arrays[f"grad_{label}.{name}"] = p.grad.numpy().copy()
    model.zero_grad()
    return arrays, terms


def npz_members(path: Path) -> dict[str, bytes]:
    """The raw bytes of every member of an .npz (np.savez stamps the zip with the time)."""
    with zipfile.ZipFile(path) as archive:
        return {info.filename: archive.read(info) for info in archive.infolist()}


def checkpoint_contents(path: Path) -> tuple[dict, bytes]:
    """A safetensors file's parsed JSON header and its data bytes. The header's key order is
    not fixed (safetensors keeps its metadata in a hash map), so the bytes are not either."""
    raw = path.read_bytes()
    length = int.from_bytes(raw[:8], "little")
    return json.loads(raw[8 : 8 + length]), raw[8 + length :]


def assert_same_numbers(value: np.ndarray, expected: np.ndarray, what: str) -> None:
    """Equal up to a few ulps of the dtype (see the module docstring)."""
    assert value.dtype == expected.dtype and value.shape == expected.shape, what
    eps = float(np.finfo(expected.dtype).eps) if expected.dtype.kind == "f" else 0.0
    scale = float(np.max(np.abs(expected))) if expected.size else 0.0
    np.testing.assert_allclose(value, expected, rtol=64 * eps, atol=64 * eps * scale, err_msg=what)


def write_fixtures() -> None:
    """Write the fixtures. Run only on the code before the multi-input change."""
    FIXTURES.mkdir(parents=True, exist_ok=True)
    dataset = simulated_data()
    dataset.save(FIXTURES / "data.npz")
    dataset.save(FIXTURES / "data.csv")
    ragged(dataset).save(FIXTURES / "ragged.npz")
    ragged(dataset).save(FIXTURES / "ragged.csv")
    for variant in VARIANTS:
        model = build(variant, dataset)
        save_checkpoint(FIXTURES / f"{variant}.safetensors", model, info={"golden": variant})
        arrays, terms = outputs(model, dataset)
        np.savez_compressed(FIXTURES / f"{variant}_outputs.npz", **arrays)
        (FIXTURES / f"{variant}_losses.json").write_text(json.dumps(terms, indent=1) + "\n")


# -- the tests -------------------------------------------------------------------------------


def test_fixtures_are_small() -> None:
    total = sum(p.stat().st_size for p in FIXTURES.iterdir())
    assert 0 < total < 300_000


@pytest.mark.parametrize("name", ["data", "ragged"])
def test_data_files_load_to_the_same_arrays(name: str) -> None:
    expected = simulated_data() if name == "data" else ragged(simulated_data())
    for suffix in (".npz", ".csv"):
        loaded = Dataset.load(FIXTURES / f"{name}{suffix}")
        assert loaded.dt == expected.dt
        assert loaded.state_names == expected.state_names
        assert len(loaded) == len(expected)
        for a, b in zip(loaded.trajectories(), expected.trajectories(), strict=True):
            assert a.u.shape == b.u.shape and a.x.shape == b.x.shape
            assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
        if suffix == ".npz":
            assert loaded.system == expected.system
            assert loaded.metadata == expected.metadata


@pytest.mark.parametrize("name", ["data", "ragged"])
def test_data_files_are_written_byte_for_byte_as_before(name: str, tmp_path: Path) -> None:
    dataset = simulated_data() if name == "data" else ragged(simulated_data())
    dataset.save(tmp_path / f"{name}.csv")
    assert (tmp_path / f"{name}.csv").read_bytes() == (FIXTURES / f"{name}.csv").read_bytes()
    dataset.save(tmp_path / f"{name}.npz")
    assert npz_members(tmp_path / f"{name}.npz") == npz_members(FIXTURES / f"{name}.npz")
    # And a loaded file saves to the same bytes again.
    Dataset.load(FIXTURES / f"{name}.csv").save(tmp_path / "again.csv")
    assert (tmp_path / "again.csv").read_bytes() == (FIXTURES / f"{name}.csv").read_bytes()
    Dataset.load(FIXTURES / f"{name}.npz").save(tmp_path / "again.npz")
    assert npz_members(tmp_path / "again.npz") == npz_members(FIXTURES / f"{name}.npz")


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_checkpoint_is_written_byte_for_byte_as_before(variant: str, tmp_path: Path) -> None:
    model = build(variant, Dataset.load(FIXTURES / "data.npz"))
    path = save_checkpoint(tmp_path / "model.safetensors", model, info={"golden": variant})
    header, data = checkpoint_contents(path)
    expected_header, expected_data = checkpoint_contents(FIXTURES / f"{variant}.safetensors")
    # Since the tensor checksums (issue 25), the metadata also holds a SHA-256 per tensor; the
    # rest of the header, flinn's own header string included, is as before character for
    # character.
    checksums = json.loads(header["__metadata__"].pop("sha256"))
    assert set(checksums) == set(header) - {"__metadata__"}
    assert "sha256" not in expected_header["__metadata__"]
    assert header == expected_header
    assert len(data) == len(expected_data)
    fresh = load_checkpoint(path).model.state_dict()
    for key, value in (
        load_checkpoint(FIXTURES / f"{variant}.safetensors").model.state_dict().items()
    ):
        assert_same_numbers(fresh[key].numpy(), value.numpy(), key)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_reloaded_checkpoint_computes_the_same_numbers(variant: str) -> None:
    dataset = Dataset.load(FIXTURES / "data.npz")
    ckpt = load_checkpoint(FIXTURES / f"{variant}.safetensors")
    assert ckpt.info == {"golden": variant}
    assert ckpt.model.config == ModelConfig(**SMALL, **VARIANTS[variant])
    fresh = build(variant, dataset)
    saved_state, fresh_state = ckpt.model.state_dict(), fresh.state_dict()
    assert saved_state.keys() == fresh_state.keys()
    for key, value in saved_state.items():
        assert_same_numbers(fresh_state[key].numpy(), value.numpy(), key)

    expected = np.load(FIXTURES / f"{variant}_outputs.npz")
    expected_terms = json.loads((FIXTURES / f"{variant}_losses.json").read_text())
    for model in (ckpt.model, fresh):
        arrays, terms = outputs(model, dataset)
        assert sorted(arrays) == sorted(expected.files)
        for key, value in arrays.items():
            assert_same_numbers(value, expected[key], key)
        assert terms.keys() == expected_terms.keys()
        for key, value in terms.items():
            assert value == pytest.approx(expected_terms[key], rel=1e-12, abs=1e-300), key


if __name__ == "__main__":
    write_fixtures()
