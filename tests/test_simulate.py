"""Tests for batched simulation: RK4 against solve_ivp, convergence, noise, argument checks."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import torch

import flinn.simulate
from flinn.errors import ArgumentError
from flinn.generation import simulate_dataset, simulate_experiment
from flinn.signals import ConstantInput, MultiSine
from flinn.simulate import Simulation, rk4, sampling_periods, simulate, solve_reference
from flinn.systems import C1, C2, C3, FunctionSystem


def _random_case(system, count: int, duration: float, seed: int):
    x0 = system.sample_initial_states(count, torch.Generator().manual_seed(seed))
    return x0, MultiSine.sample(count, duration, seed=seed + 100)


@pytest.mark.parametrize("system", [C1(), C2()], ids=["c1", "c2"])
def test_rk4_matches_reference_on_smooth_systems(system):
    rate = system.paper.rate
    steps = round(2.0 * rate)
    x0, u = _random_case(system, 3, 2.0, seed=1)
    xs = rk4(system, x0, u, 1.0 / rate, steps)  # default substeps
    assert xs.shape == (3, steps + 1, system.n) and xs.dtype == torch.float64
    torch.testing.assert_close(xs[:, 0], x0, rtol=0, atol=0)
    ref = solve_reference(system, x0, u, np.arange(steps + 1) / rate, rtol=1e-10)
    assert np.abs(xs.numpy() - ref).max() < 1e-6


def test_rk4_error_shrinks_with_substeps_on_discontinuous_c3():
    # sgn(x4) in the friction makes the vector field discontinuous, so RK4 loses its order
    # (the error falls roughly in proportion to the sub-step, not its fourth power). DOP853 at
    # rtol 1e-10 takes under a second here; LSODA and Radau references agreed with it to ~1e-7,
    # far below the RK4 errors compared.
    system = C3()
    x0, u = _random_case(system, 1, 1.0, seed=0)
    dt, steps = 1.0 / 200.0, 200
    ref = solve_reference(system, x0, u, np.arange(steps + 1) * dt, rtol=1e-10, atol=1e-12)
    errors = [np.abs(rk4(system, x0, u, dt, steps, m).numpy() - ref).max() for m in (2, 8, 32)]
    assert errors[0] < 1e-2
    assert errors[1] < 0.8 * errors[0]
    assert errors[2] < 0.8 * errors[1]


def _linear_case():
    """x' = A x + b u with constant u: exact x(t) = e^{At} x0 + A^{-1} (e^{At} - I) b u."""
    a = torch.tensor([[0.0, 1.0], [-4.0, -0.5]], dtype=torch.float64)
    b = torch.tensor([0.0, 1.0], dtype=torch.float64)
    system = FunctionSystem(f=lambda x: x @ a.T, g=lambda x: b.expand_as(x), dim=2)
    x0 = torch.tensor([[1.0, 0.0], [0.0, 2.0]], dtype=torch.float64)
    levels = np.array([0.3, -1.0])

    def exact(t: float) -> np.ndarray:
        e = scipy.linalg.expm(a.numpy() * t)
        forced = np.linalg.solve(a.numpy(), (e - np.eye(2)) @ b.numpy())
        return x0.numpy() @ e.T + np.outer(levels, forced)

    return system, x0, ConstantInput(2, levels), exact


def test_rk4_is_fourth_order_on_a_linear_system():
    system, x0, u, exact = _linear_case()
    errs = [
        np.abs(rk4(system, x0, u, 0.1, 10, m)[:, -1].numpy() - exact(1.0)).max() for m in (1, 2)
    ]
    assert errs[1] < 1e-5
    assert 12.0 < errs[0] / errs[1] < 20.0  # ~2^4 when the step halves


def test_solve_reference_matches_the_closed_form_across_breakpoints():
    system, x0, u, exact = _linear_case()
    times = np.array([0.0, 0.35, 1.0])
    ref = solve_reference(system, x0, u, times, breakpoints=[0.5, 0.35, 7.0])
    assert ref.shape == (2, 3, 2)
    for k, t in enumerate(times):
        np.testing.assert_allclose(ref[:, k], exact(t), rtol=0, atol=1e-9)


def test_simulate_returns_numpy_and_inputs_at_sample_times():
    system = C2()
    x0, u = _random_case(system, 4, 0.5, seed=2)
    sim = simulate(system, x0, u, 0.01, 50)
    assert isinstance(sim, Simulation)
    assert sim.times.shape == (51,) and sim.x_true.shape == (4, 51, 3) and sim.u.shape == (4, 51)
    assert sim.dt == pytest.approx(0.01, abs=1e-15) and sim.trajectories == 4
    np.testing.assert_allclose(sim.u, u.sample_at(sim.times).numpy(), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(sim.x_measured, sim.x_true)  # no noise: identical copies
    np.testing.assert_allclose(sim.x_true, rk4(system, x0, u, 0.01, 50).numpy(), rtol=0, atol=0)


def test_measurement_noise_has_the_requested_variance_and_leaves_x_true_alone():
    system = C2()
    x0, u = _random_case(system, 50, 0.5, seed=3)
    clean = simulate(system, x0, u, 0.01, 50)
    noisy = simulate(system, x0, u, 0.01, 50, measurement_noise_var=0.05, seed=9)
    np.testing.assert_allclose(noisy.x_true, clean.x_true, rtol=0, atol=0)
    resid = (noisy.x_measured - noisy.x_true).ravel()  # 50 * 51 * 3 = 7650 draws
    # Standard error of a sample variance is var * sqrt(2 / n) ~ 8e-4; allow ~5 of them.
    assert abs(resid.var() - 0.05) < 0.004
    assert abs(resid.mean()) < 5 * np.sqrt(0.05 / resid.size)


def test_process_noise_changes_x_true_and_is_seeded():
    system = C2()
    x0, u = _random_case(system, 5, 0.5, seed=4)
    clean = simulate(system, x0, u, 0.01, 50)
    noisy = simulate(system, x0, u, 0.01, 50, process_noise_var=0.05, seed=9)
    np.testing.assert_allclose(noisy.x_true[:, 0], clean.x_true[:, 0], rtol=0, atol=0)
    assert np.abs(noisy.x_true[:, 1:] - clean.x_true[:, 1:]).min(axis=2).max() > 1e-3
    again = simulate(system, x0, u, 0.01, 50, process_noise_var=0.05, seed=9)
    np.testing.assert_allclose(again.x_true, noisy.x_true, rtol=0, atol=0)
    other = simulate(system, x0, u, 0.01, 50, process_noise_var=0.05, seed=10)
    assert np.abs(other.x_true - noisy.x_true).max() > 1e-3
    # The first period's increment is the noise-free one plus the noise draw: its spread
    # over 5 x 3 components is of the requested scale.
    first = noisy.x_true[:, 1] - clean.x_true[:, 1]
    assert 0.05 / 10 < first.var() < 0.05 * 10


def test_blow_up_names_system_trajectory_and_time():
    system = FunctionSystem(
        f=lambda x: x**2, g=lambda x: torch.zeros_like(x), dim=1, name="quadratic"
    )
    x0 = torch.tensor([[0.1], [10.0]], dtype=torch.float64)  # the second escapes at t = 0.1 s
    with pytest.raises(FloatingPointError, match=r"'quadratic'.*trajectory 1.*t = 0\.1"):
        rk4(system, x0, ConstantInput(2), 0.01, 30)


def test_simulate_rejects_bad_arguments():
    system = C1()
    x0 = torch.zeros(2, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match="dt"):
        rk4(system, x0, ConstantInput(2), 0.0, 5)
    with pytest.raises(ValueError, match="steps"):
        rk4(system, x0, ConstantInput(2), 0.1, 0)
    with pytest.raises(ValueError, match=r"x0 must have shape \(N, 2\)"):
        rk4(system, torch.zeros(2, 3), ConstantInput(2), 0.1, 5)
    with pytest.raises(ValueError, match=r"u_fn\(t\) must return shape \(2,\)"):
        rk4(system, x0, ConstantInput(3), 0.1, 5)
    with pytest.raises(ValueError, match="finite"):
        simulate(system, torch.full((2, 2), float("nan")), ConstantInput(2), 0.1, 5)
    with pytest.raises(ValueError, match="measurement_noise_var"):
        simulate(system, x0, ConstantInput(2), 0.1, 5, measurement_noise_var=-1.0)


@pytest.mark.parametrize(
    "call",
    [
        lambda: rk4(C1(), torch.zeros(1, 3), ConstantInput(1), 0.1, 1),
        lambda: rk4(C1(), torch.full((1, 2), float("nan")), ConstantInput(1), 0.1, 1),
        lambda: rk4(C1(), torch.zeros(1, 2), ConstantInput(1), -0.1, 1),
        lambda: rk4(C1(), torch.zeros(1, 2), ConstantInput(1), 0.1, 0),
        lambda: simulate_dataset(C1(), trajectories=1, duration=1.0, rate=0.0),
        lambda: simulate_dataset(C1(), trajectories=1, duration=0.15, rate=10.0),
        lambda: simulate_dataset(FunctionSystem(lambda x: x, lambda x: x, dim=1)),
    ],
    ids=["x0_shape", "x0_nan", "dt", "steps", "rate", "duration_grid", "no_defaults"],
)
def test_bad_arguments_raise_argument_error(call):
    # ArgumentError is a FlinnError (one CLI line, exit 2) and still a ValueError.
    with pytest.raises(ArgumentError) as info:
        call()
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value)


def test_sampling_periods_counts_whole_periods_only():
    assert sampling_periods(0.1, 0.001) == 100
    assert sampling_periods(2.0, 1 / 200) == 400
    with pytest.raises(ArgumentError, match="whole number of sampling periods"):
        sampling_periods(0.1005, 0.001)
    with pytest.raises(ArgumentError, match="dt"):
        sampling_periods(1.0, 0.0)
    with pytest.raises(ArgumentError, match="duration"):
        sampling_periods(float("nan"), 0.1)


# Values produced by the simulator before its fast paths (commit 54dccab, the one-torch-path
# RK4), pinned so that any change of the integrator shows: generated data must stay within
# 1e-12 of them. Case: (system, trajectories, duration s, rate Hz, options), seed 7.
PINNED = {
    "c1": (
        (C1(), 3, 0.3, 1000.0, {}),
        [
            [1.9952308854806733, -3.232729718343524],
            [1.3327248235053106, -1.3835274694373236],
            [0.984841403157697, -3.319778211729088],
        ],
        [-2.3391981395218067, 0.4985539900637285, 0.6964702839464624],
    ),
    "c1_noise": (
        (C1(), 2, 0.2, 1000.0, {"measurement_noise_var": 0.01, "process_noise_var": 1e-4}),
        [[2.795554381487421, -2.3170575550989927], [1.7830743757298666, -1.471001235385836]],
        [0.9968882435276298, -0.04420096978305871],
    ),
    "c2": (
        (C2(), 4, 1.0, 200.0, {}),
        [
            [7.599700327757841, -2.434172072647496, 1.6988064372971574],
            [-2.0976948199059273, 1.4335130426705336, -4.7775783764166295],
            [2.3364114541349976, 4.241000256786391, -1.603724950244772],
            [-2.745269819086032, -1.0465694020146554, 4.1896831104787955],
        ],
        [0.7046404122110321, 1.4931172680428417, -1.1362978296769002, -1.5760809791648307],
    ),
    "c3": (
        (C3(), 3, 1.0, 200.0, {}),
        [
            [-1.175513270443101, -2.282448976181879, -1.83030291787844, 2.259712462191313],
            [-0.48968405530969794, -0.38276338863689946, -1.1330646515091412, 1.426664093960613],
            [0.6205312491012951, 0.1435965417786643, 1.2693280125725033, 5.535661841295989],
        ],
        [-0.9189926312150927, -0.29957828835498795, 0.7912125535775322],
    ),
    "c1_zero": (
        (C1(), 2, 0.2, 1000.0, {"zero_input": True}),
        [[2.649642445244363, -2.5487863232764933], [1.5403123379356827, -1.5408311408583257]],
        [0.0, 0.0],
    ),
}
PINNED_MEASURED = [2.972923859761165, -2.3082680292240103]  # c1_noise, trajectory 0, last


@pytest.mark.parametrize("path", ["scalar", "torch"])
@pytest.mark.parametrize("name", sorted(PINNED))
def test_generated_data_is_pinned(name, path, monkeypatch):
    if path == "torch":  # the batched path, whatever the batch size
        monkeypatch.setattr(flinn.simulate, "SCALAR_MAX_BATCH", 0)
    (system, count, duration, rate, options), last, u57 = PINNED[name]
    exp = simulate_experiment(system, count, duration, rate, seed=7, **options)
    sim = exp.simulation
    np.testing.assert_allclose(sim.x_true[:, -1], last, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sim.u[:, 57], u57, rtol=1e-12, atol=1e-12)
    if name == "c1_noise":
        np.testing.assert_allclose(sim.x_measured[0, -1], PINNED_MEASURED, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("system", [C1(), C2(), C3(), C1().uncertain(), C3().uncertain()])
def test_scalar_twin_matches_the_torch_dynamics(system):
    gen = torch.Generator().manual_seed(0)
    low, high = (torch.tensor(b, dtype=torch.float64) for b in system.initial_box)
    x = 1.5 * (low + (high - low) * torch.rand(500, system.n, generator=gen, dtype=torch.float64))
    x[:3, 0] = x[:3, system.n // 2]  # C3: x1 = x3 puts the spring's sgn at 0
    x[3:6, -1] = 0.0  # C3: sgn(x4) = 0
    u = 5.0 * torch.randn(500, generator=gen, dtype=torch.float64)
    torch_rhs = system.dynamics(x, u)
    twin = torch.tensor(
        [system.scalar_dynamics(xi, ui) for xi, ui in zip(x.tolist(), u.tolist(), strict=True)],
        dtype=torch.float64,
    )
    # The same operations in the same order; only libm's last bit may differ.
    torch.testing.assert_close(twin, torch_rhs, rtol=1e-14, atol=1e-14)


def test_scalar_twin_is_not_used_by_a_subclass_that_changes_the_dynamics():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Faster(C1):
        def f(self, x):
            return 2.0 * super().f(x)

    assert flinn.simulate._scalar_twin(C1()) is not None
    assert flinn.simulate._scalar_twin(Faster()) is None
    x0 = torch.tensor([[1.0, -2.0]], dtype=torch.float64)
    u = MultiSine.sample(1, 0.05, seed=2)
    fast, torch_path = rk4(Faster(), x0, u, 1e-3, 50), rk4(C1(), x0, u, 1e-3, 50)
    assert float((fast - torch_path).abs().max()) > 1e-3  # it integrated its own f


@pytest.mark.parametrize("system", [C1(), C3()])
def test_scalar_and_torch_paths_agree_with_noise_and_plain_callables(system, monkeypatch):
    x0 = system.sample_initial_states(3, torch.Generator().manual_seed(4))
    signal = MultiSine.sample(3, 0.5, seed=5)

    def plain(t):  # not an InputSignal: evaluated time by time
        return signal(t)

    options = dict(measurement_noise_var=1e-3, process_noise_var=1e-5, seed=6)
    runs = {}
    for path, limit in (("scalar", 32), ("torch", 0)):
        monkeypatch.setattr(flinn.simulate, "SCALAR_MAX_BATCH", limit)
        runs[path] = simulate(system, x0, plain, 0.01, 50, **options)
    for field in ("x_true", "x_measured", "u"):
        a, b = getattr(runs["scalar"], field), getattr(runs["torch"], field)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=field)
