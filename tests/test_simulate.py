"""Tests for batched simulation: RK4 against solve_ivp, convergence, noise, argument checks;
m inputs: one input is the pre-merge run, zero-order hold is exact on block Brunovsky chains
and matches solve_ivp on the two-link arm, one independent multi-sine per input."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import scipy.linalg
import torch
from scipy.integrate import solve_ivp
from torch import Tensor

import flinn.simulate
from flinn.brunovsky import block_brunovsky, block_brunovsky_zoh
from flinn.errors import ArgumentError
from flinn.generation import simulate_dataset, simulate_experiment
from flinn.signals import ConstantInput, MultiSine, MultiSineConfig
from flinn.simulate import (
    MultiInput,
    Simulation,
    multi_sine_input,
    rk4,
    sampling_periods,
    simulate,
    solve_reference,
)
from flinn.systems import C1, C2, C3, ControlAffineSystem, FunctionSystem
from flinn.systems.multi_input import MixedChains, TwoLinkArm

F64 = torch.float64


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


# -- m inputs ---------------------------------------------------------------------------------

# Pre-merge numbers, frozen from commit c88fdcc (simulate_multi_experiment before the single-
# and multi-input simulators became one): C1 as a one-input MultiInputSystem, hold "signal",
# 0.3 s at 1 kHz, seed 3 (then asserted equal to the single-input experiment to 1e-12), and
# the two-input systems with the zero-order hold, with and without noise. Per case: states at
# the last sample, then inputs at the last sample (or the measured states), then for C1 the
# states at sample 150; the first three trajectories.
PRE_MERGE = {
    "c1_signal_40": (
        [
            [-3.123399183287476, -5.731745154222137],
            [1.6409467243277693, -5.766492226832425],
            [2.302788839807992, 5.463029468338194],
        ],
        [-1.2594089767778125, 0.27438791457973755, 0.40146910928652646],
        [
            [-3.6963645981246156, -5.617459493818928],
            [2.970425481728086, -5.811099586767102],
            [1.8284730039791655, 5.535519243491861],
        ],
    ),
    "c1_signal_5": (
        [
            [-3.0812358142266154, -5.158951410342722],
            [1.5656615058085006, -6.404755912292843],
            [2.415288008467199, 6.396639723683598],
        ],
        [0.9014532624966872, -0.6436425067603084, 0.28115061208482073],
        [
            [-3.6850381526537093, -5.35777948493721],
            [2.9514917096869238, -6.181378416843119],
            [1.8636030377033774, 6.059346952398689],
        ],
    ),
    "arm_zoh": (
        [
            [1.6375367444676827, 3.2608543786688022, 3.834664126550401, 4.170592882044565],
            [2.0806054468338755, -1.478512969828094, 1.7412456891055177, -2.1959922301804444],
            [-2.7196263588833762, 0.9809025848744082, 0.10812593920652254, 7.506936622157268],
        ],
        [
            [9.479479347115795, 0.5513160955092575],
            [-1.0931729369933467, -0.7905101284960897],
            [-14.81592375648738, 1.7916814107747778],
        ],
    ),
    "arm_noise": (
        [
            [2.803428367716655, -0.28600725922488923, 1.4721255709972105, 0.6387856106026779],
            [-0.6802705683104752, 1.7575444494498889, -3.59523879830006, 3.0532344796861874],
        ],
        [
            [2.8205987973075057, -0.3174412572280997, 1.5169775119452007, 0.5666045351345774],
            [-0.6466096866390623, 1.7894388175838913, -3.546802820631886, 3.0352381344307786],
        ],
    ),
    "mixed_zoh": (
        [
            [2.383663088868759, 4.886955908259513, 0.6398138163835045],
            [2.6153840219995406, 2.7689655224683873, -0.9638823681815699],
            [2.170544145112237, 1.4157533662770894, -1.7347218196346885],
        ],
        [
            [2.369869836778949, 0.3675440636728383],
            [-0.2732932342483367, -0.5270067523307265],
            [-3.703980939121845, 1.1944542738498518],
        ],
    ),
    "mixed_noise": (
        [
            [2.512708650419402, -0.5801101600210741, 0.26684049238784974],
            [2.1373482413404825, -0.7118474511526621, 1.1268140325704334],
        ],
        [
            [2.5220536031997036, -0.5619689998846161, 0.26552929413700505],
            [2.1412907281163007, -0.6684501767995263, 1.0819053258824525],
        ],
    ),
}


@pytest.mark.parametrize("count", [40, 5], ids=["batched-path", "scalar-path"])
def test_one_input_is_the_pre_merge_multi_input_run(count: int) -> None:
    # Above 32 trajectories the torch path runs, below it python floats on inputs from
    # sample_at, whose last bits differ from signal(t): 1e-12 covers both.
    exp = simulate_experiment(C1(), trajectories=count, duration=0.3, rate=1000.0, seed=3)
    last, u_last, middle = PRE_MERGE[f"c1_signal_{count}"]
    assert np.abs(exp.simulation.x[:3, -1] - last).max() <= 1e-12
    assert np.abs(exp.simulation.u[:3, -1] - u_last).max() <= 1e-14
    assert np.abs(exp.simulation.x[:3, 150] - middle).max() <= 1e-12
    # the same run through a one-signal MultiInput: the public m = 1 shapes, the same floats
    again = simulate(C1(), exp.simulation.x_true[:, 0], MultiInput([exp.signal]), 1e-3, 300)
    assert again.u.shape == (count, 301) and again.hold == "signal"
    assert np.array_equal(again.x, exp.simulation.x) and np.array_equal(again.u, exp.simulation.u)
    assert isinstance(again.signal, MultiInput)
    assert again.dt == pytest.approx(1e-3, rel=1e-12) and again.trajectories == count


@pytest.mark.parametrize("name", ["arm", "mixed"])
def test_two_inputs_are_the_pre_merge_runs(name: str) -> None:
    system = {"arm": TwoLinkArm(), "mixed": MixedChains()}[name]
    sim = simulate_experiment(system, trajectories=3, duration=0.2, rate=200.0, seed=1).simulation
    last, u_last = PRE_MERGE[f"{name}_zoh"]
    assert sim.hold == "zoh" and sim.u.shape == (3, 41, 2)
    assert np.abs(sim.x[:, -1] - last).max() <= 1e-12 * (1 + np.abs(last).max())
    assert np.abs(sim.u[:, -1] - u_last).max() <= 1e-14 * (1 + np.abs(u_last).max())
    noisy = simulate_experiment(
        system, 2, 0.2, 200.0, seed=4, process_noise_var=1e-4, measurement_noise_var=1e-3
    ).simulation
    last, measured = PRE_MERGE[f"{name}_noise"]
    assert np.abs(noisy.x[:, -1] - last).max() <= 1e-12 * (1 + np.abs(last).max())
    assert np.abs(noisy.measured[:, -1] - measured).max() <= 1e-12 * (1 + np.abs(last).max())


@dataclass(frozen=True)
class _Chains(ControlAffineSystem):
    """The block Brunovsky chains themselves: x' = A_c x + B_c u."""

    chain: tuple[int, ...] = (3, 1)

    @property  # type: ignore[misc]
    def state_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(f"z{i}" for i in range(sum(self.chain)))

    @property  # type: ignore[misc]
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(f"v{j}" for j in range(len(self.chain)))

    def f(self, x: Tensor) -> Tensor:
        a, _ = block_brunovsky(self.chain)
        return x @ torch.from_numpy(a).T

    def G(self, x: Tensor) -> Tensor:
        _, b = block_brunovsky(self.chain)
        return torch.from_numpy(b).expand(x.shape[0], *b.shape)


@pytest.mark.parametrize("chain", [(3, 1), (2, 2), (4,), (1, 2, 1)])
@pytest.mark.parametrize("substeps", [1, 7])
def test_zoh_is_exact_on_block_brunovsky_chains(chain: tuple[int, ...], substeps: int) -> None:
    # RK4 is exact for x' = A x + B u with u constant when A^4 = 0 (chains of length <= 4),
    # so the simulated samples are the exact ZOH map of block_brunovsky_zoh, to round-off.
    system = _Chains(chain)
    gen = torch.Generator().manual_seed(0)
    n, m, steps, dt = sum(chain), len(chain), 50, 0.05
    x0 = torch.randn(6, n, generator=gen, dtype=F64)
    u = torch.randn(6, steps + 1, m, generator=gen, dtype=F64)
    sim = simulate(system, x0, u, dt, substeps=substeps)
    assert sim.hold == "zoh" and sim.signal is None
    assert np.array_equal(sim.u.reshape(u.shape), u.numpy())
    ad, bd = block_brunovsky_zoh(chain, dt)
    x = x0.numpy()
    for k in range(steps):
        x = x @ ad.T + u[:, k].numpy() @ bd.T
        scale = 1.0 + np.abs(x).max()
        assert np.abs(sim.x[:, k + 1] - x).max() <= 1e-12 * scale


def test_zoh_matches_solve_ivp_on_the_arm() -> None:
    arm = TwoLinkArm()
    signal = multi_sine_input(2, 0.5, arm.input_box, seed=4)
    x0 = arm.sample_initial_states(2, torch.Generator().manual_seed(5))
    sim = simulate(arm, x0, signal, dt=5e-3, steps=100, substeps=10)
    for i in range(2):
        y = x0[i].numpy()
        for k in range(100):
            u = torch.from_numpy(sim.u[i : i + 1, k])

            def rhs(t: float, s: np.ndarray, u: Tensor = u) -> np.ndarray:
                return arm.dynamics(torch.from_numpy(s).reshape(1, 4), u)[0].numpy()

            sol = solve_ivp(rhs, (0.0, 5e-3), y, method="DOP853", rtol=1e-12, atol=1e-12)
            y = sol.y[:, -1]
            assert np.abs(sim.x[i, k + 1] - y).max() <= 1e-8 * (1 + np.abs(y).max())


def test_zoh_holds_each_sample() -> None:
    system = MixedChains()
    signal = multi_sine_input(4, 0.4, system.input_box, seed=6)
    x0 = system.sample_initial_states(4, torch.Generator().manual_seed(7))
    zoh = simulate(system, x0, signal, dt=0.01, steps=40)
    smooth = simulate(system, x0, signal, dt=0.01, steps=40, hold="signal")
    logged = simulate(system, x0, zoh.u, dt=0.01)
    assert np.array_equal(zoh.u, smooth.u)  # logged at the sample times either way
    assert np.array_equal(logged.x, zoh.x)  # the signal mattered only at the samples
    assert np.abs(zoh.x - smooth.x).max() > 1e-5  # the stage-time inputs differ
    # a constant input: both holds are the same
    const = MultiInput([ConstantInput(4, 0.3), ConstantInput(4, -0.2)])
    a = simulate(system, x0, const, dt=0.01, steps=20)
    b = simulate(system, x0, const, dt=0.01, steps=20, hold="signal")
    assert np.array_equal(a.x, b.x)
    assert np.array_equal(a.u[0, 0], np.array([0.3, -0.2]))


# -- excitation ------------------------------------------------------------------------------


def test_one_independent_multi_sine_per_input() -> None:
    box = ((-2.0, 1.0), (4.0, 3.0))  # centres (1, 2), half-widths (3, 1)
    signal = multi_sine_input(3, 1.0, box, seed=11)
    assert (signal.count, signal.m) == (3, 2)
    s0 = MultiSine.sample(3, 1.0, MultiSineConfig(), seed=11)
    seed1 = int(np.random.SeedSequence([11, 1]).generate_state(1)[0])
    s1 = MultiSine.sample(3, 1.0, MultiSineConfig(), seed=seed1)
    times = np.linspace(0.0, 1.0, 101)
    u = signal.sample_at(times)
    assert u.shape == (3, 101, 2)
    assert torch.allclose(u[..., 0], 1.0 + 3.0 * s0.sample_at(times), rtol=0, atol=1e-15)
    assert torch.allclose(u[..., 1], 2.0 + 1.0 * s1.sample_at(times), rtol=0, atol=1e-15)
    assert float((s0.sample_at(times) - s1.sample_at(times)).abs().max()) > 0.1
    # the call and the vectorized form agree; breakpoints are the union
    for t in (0.0, 0.33, 0.99):
        assert torch.allclose(signal(t), signal.sample_at([t])[:, 0], rtol=0, atol=1e-14)
    assert np.array_equal(signal.breakpoints, np.unique(np.r_[s0.breakpoints, s1.breakpoints]))
    rebuilt = MultiInput.from_metadata(signal.to_metadata())
    assert torch.equal(rebuilt.sample_at(times), u)


def test_a_bounded_excitation_stays_in_the_box() -> None:
    # amplitudes summing to 1: |s| <= 1, so u stays inside the box (the filter keeps the bound)
    config = MultiSineConfig(n_sines=3, amplitude_mean=1 / 3, amplitude_std=0.0)
    box = ((-10.0, -5.0), (10.0, 5.0))
    u = multi_sine_input(20, 2.0, box, config, seed=12).sample_at(np.linspace(0, 2, 2001))
    assert bool((u[..., 0].abs() <= 10.0).all()) and bool((u[..., 1].abs() <= 5.0).all())
    assert float(u[..., 0].abs().max()) > 5.0  # and uses it


def test_experiment_is_reproducible_and_in_the_box() -> None:
    arm = TwoLinkArm()
    a = _experiment(arm, trajectories=3, duration=0.2, rate=200.0, seed=1)
    b = _experiment(arm, trajectories=3, duration=0.2, rate=200.0, seed=1)
    c = _experiment(arm, trajectories=3, duration=0.2, rate=200.0, seed=2)
    assert a.x.shape == (3, 41, 4) and a.u.shape == (3, 41, 2)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert not np.array_equal(a.x[:, 0], c.x[:, 0]) and not np.array_equal(a.u, c.u)
    low, high = np.array(arm.initial_box[0]), np.array(arm.initial_box[1])
    assert ((a.x[:, 0] >= low) & (a.x[:, 0] <= high)).all()
    assert np.isfinite(a.x).all() and np.allclose(a.times, np.arange(41) / 200.0, atol=1e-15)


# -- mistakes --------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Blowup(ControlAffineSystem):
    state_names = ("x",)
    input_names = ("u",)

    def f(self, x: Tensor) -> Tensor:
        return x**2

    def G(self, x: Tensor) -> Tensor:
        return torch.zeros_like(x).unsqueeze(-1)


def test_mistakes() -> None:
    arm = TwoLinkArm()
    x0 = torch.zeros(2, 4, dtype=F64)
    sig = multi_sine_input(2, 0.1, arm.input_box)
    with pytest.raises(ArgumentError, match="hold"):
        simulate(arm, x0, sig, 0.01, 5, hold="foh")
    with pytest.raises(ArgumentError, match="dt"):
        simulate(arm, x0, sig, 0.0, 5)
    with pytest.raises(ArgumentError, match="x0"):
        simulate(arm, torch.zeros(2, 3), sig, 0.01, 5)
    with pytest.raises(ArgumentError, match="steps"):
        simulate(arm, x0, sig, 0.01)
    with pytest.raises(ArgumentError, match=r"u_fn\(t\) must return shape \(2, 2\)"):
        simulate(arm, x0, lambda t: torch.zeros(2), 0.01, 5)
    with pytest.raises(ArgumentError, match="shape"):
        simulate(arm, x0, np.zeros((2, 6, 3)), 0.01)
    with pytest.raises(ArgumentError, match="steps"):
        simulate(arm, x0, np.zeros((2, 6, 2)), 0.01, steps=4)
    with pytest.raises(ArgumentError, match="zoh"):
        simulate(arm, x0, np.zeros((2, 6, 2)), 0.01, hold="signal")
    with pytest.raises(ArgumentError, match="MultiInput"):
        simulate(arm, x0, 3.0, 0.01, 5)  # type: ignore[arg-type]
    with pytest.raises(ArgumentError, match="one count"):
        MultiInput([ConstantInput(2), ConstantInput(3)])
    with pytest.raises(ArgumentError, match="2 values"):
        MultiInput([ConstantInput(2), ConstantInput(2)], offset=[0.0])
    with pytest.raises(ArgumentError, match="low < high"):
        multi_sine_input(2, 1.0, ((1.0,), (1.0,)))
    with pytest.raises(ArgumentError, match="no paper defaults"):
        simulate_experiment(_Blowup(), trajectories=2)
    with pytest.raises(FloatingPointError, match="trajectory 1 became non-finite"):
        simulate(_Blowup(), [[0.1], [50.0]], np.zeros((2, 11, 1)), 0.1)
    assert math.isfinite(simulate(_Blowup(), [[0.1]], np.zeros((1, 3, 1)), 0.1).x.max())


def test_measurement_noise_leaves_the_true_states_and_has_its_variance() -> None:
    clean = _experiment(MixedChains(), 20, 0.5, 200.0, seed=3)
    noisy = _experiment(MixedChains(), 20, 0.5, 200.0, seed=3, measurement_noise_var=0.01)
    assert np.array_equal(clean.measured, clean.x)
    np.testing.assert_array_equal(noisy.x, clean.x)  # the same true run
    err = noisy.measured - noisy.x
    assert abs(err.mean()) < 0.003 and err.std() == pytest.approx(0.1, rel=0.03)


def test_process_noise_is_added_once_per_period() -> None:
    system, var = MixedChains(), 1e-4
    sim = _experiment(system, 10, 0.2, 200.0, seed=4, process_noise_var=var)
    clean = _experiment(system, 10, 0.2, 200.0, seed=4)
    np.testing.assert_array_equal(sim.x[:, 0], clean.x[:, 0])
    assert np.abs(sim.x - clean.x).max() > 1e-3
    # One noiseless period from every noisy state: the remainder is the noise itself.
    starts, held = sim.x[:, :-1].reshape(-1, 3), sim.u[:, :-1].reshape(-1, 1, 2)
    step = simulate(system, starts, np.repeat(held, 2, axis=1), sim.dt, 1)
    kick = sim.x[:, 1:].reshape(-1, 3) - step.x[:, 1]
    assert kick.std() == pytest.approx(math.sqrt(var), rel=0.05)
    assert abs(kick.mean()) < 4 * math.sqrt(var / kick.size)  # 4 standard errors


def test_a_noisy_multi_input_dataset_records_its_noise() -> None:
    data = simulate_dataset(
        TwoLinkArm(), 3, 0.1, 200.0, seed=0, measurement_noise_var=1e-4, process_noise_var=1e-6
    )
    generator = data.metadata["generator"]
    assert generator["measurement_noise_var"] == 1e-4
    assert generator["process_noise_var"] == 1e-6
    with pytest.raises(ArgumentError, match="finite variance"):
        _experiment(TwoLinkArm(), 2, 0.1, 200.0, measurement_noise_var=-1.0)


def _experiment(system: ControlAffineSystem, *args: object, **kwargs: object) -> Simulation:
    """The simulation of :func:`simulate_experiment` (the former ``simulate_multi_experiment``)."""
    return simulate_experiment(system, *args, **kwargs).simulation  # type: ignore[arg-type]


def test_a_datasets_read_only_arrays_are_simulated_without_a_warning() -> None:
    """x0 and logged inputs straight from a Dataset (read-only numpy arrays): the same
    states as from writable copies, and no torch warning (the suite turns warnings into
    errors)."""
    data = simulate_dataset(C1(), trajectories=2, duration=0.05, rate=100.0, seed=0)
    assert not data.x.flags.writeable and not data.u.flags.writeable
    got = flinn.simulate.simulate(C1(), data.x[:, 0], data.u, dt=data.dt)
    want = flinn.simulate.simulate(C1(), data.x[:, 0].copy(), data.u.copy(), dt=data.dt)
    np.testing.assert_array_equal(got.x_true, want.x_true)
