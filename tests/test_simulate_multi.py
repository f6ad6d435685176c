"""Multi-input RK4 simulation: one input is the single-input simulator's floats, zero-order
hold is exact on block Brunovsky chains and matches solve_ivp on the two-link arm, one
independent multi-sine per input."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp
from torch import Tensor

from flinn.brunovsky import block_brunovsky, block_brunovsky_zoh
from flinn.errors import ArgumentError
from flinn.generation import simulate_experiment
from flinn.signals import ConstantInput, MultiSine, MultiSineConfig
from flinn.simulate_multi import (
    MultiInput,
    MultiInputSimulation,
    multi_sine_input,
    simulate_multi,
    simulate_multi_experiment,
)
from flinn.systems import C1
from flinn.systems.multi_input import AsMultiInput, MixedChains, MultiInputSystem, TwoLinkArm

torch.set_num_threads(1)

F64 = torch.float64


@pytest.mark.parametrize("count", [40, 5], ids=["batched-path", "scalar-path"])
def test_one_input_is_the_single_input_experiment(count: int) -> None:
    # Same seed, same sizes: the same initial states and multi-sine, RK4 with the input at
    # every stage time. Above 32 trajectories the single-input simulator runs the same torch
    # operations (bit for bit); below it runs python floats on inputs from sample_at, whose
    # last bits differ from signal(t) (the logged u to ~1e-15; the states here still agree).
    exp = simulate_experiment(C1(), trajectories=count, duration=0.3, rate=1000.0, seed=3)
    sim = simulate_multi_experiment(
        AsMultiInput(C1()), trajectories=count, duration=0.3, rate=1000.0, seed=3, hold="signal"
    )
    assert sim.x.shape == (count, 301, 2) and sim.u.shape == (count, 301, 1)
    assert np.abs(sim.x - exp.dataset.x).max() <= 1e-12
    assert np.abs(sim.u[..., 0] - exp.dataset.u).max() <= 1e-14
    if count > 32:
        assert np.array_equal(sim.x, exp.dataset.x) and np.array_equal(sim.u[..., 0], exp.dataset.u)
    # and given the experiment's own signal and states, explicitly
    again = simulate_multi(
        AsMultiInput(C1()),
        exp.simulation.x_true[:, 0],
        MultiInput([exp.signal]),
        dt=1e-3,
        steps=300,
        hold="signal",
    )
    assert np.array_equal(again.x, sim.x) and np.array_equal(again.u, sim.u)
    assert isinstance(again, MultiInputSimulation) and again.signal is not None
    assert again.dt == pytest.approx(1e-3, rel=1e-12) and again.trajectories == count


@dataclass(frozen=True)
class _Chains(MultiInputSystem):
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

    def uncertain(self) -> _Chains:
        return self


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
    sim = simulate_multi(system, x0, u, dt, substeps=substeps)
    assert sim.hold == "zoh" and sim.signal is None and np.array_equal(sim.u, u.numpy())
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
    sim = simulate_multi(arm, x0, signal, dt=5e-3, steps=100, substeps=10)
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
    zoh = simulate_multi(system, x0, signal, dt=0.01, steps=40)
    smooth = simulate_multi(system, x0, signal, dt=0.01, steps=40, hold="signal")
    logged = simulate_multi(system, x0, zoh.u, dt=0.01)
    assert np.array_equal(zoh.u, smooth.u)  # logged at the sample times either way
    assert np.array_equal(logged.x, zoh.x)  # the signal mattered only at the samples
    assert np.abs(zoh.x - smooth.x).max() > 1e-5  # the stage-time inputs differ
    # a constant input: both holds are the same
    const = MultiInput([ConstantInput(4, 0.3), ConstantInput(4, -0.2)])
    a = simulate_multi(system, x0, const, dt=0.01, steps=20)
    b = simulate_multi(system, x0, const, dt=0.01, steps=20, hold="signal")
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
    a = simulate_multi_experiment(arm, trajectories=3, duration=0.2, rate=200.0, seed=1)
    b = simulate_multi_experiment(arm, trajectories=3, duration=0.2, rate=200.0, seed=1)
    c = simulate_multi_experiment(arm, trajectories=3, duration=0.2, rate=200.0, seed=2)
    assert a.x.shape == (3, 41, 4) and a.u.shape == (3, 41, 2)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert not np.array_equal(a.x[:, 0], c.x[:, 0]) and not np.array_equal(a.u, c.u)
    low, high = np.array(arm.initial_box[0]), np.array(arm.initial_box[1])
    assert ((a.x[:, 0] >= low) & (a.x[:, 0] <= high)).all()
    assert np.isfinite(a.x).all() and np.allclose(a.times, np.arange(41) / 200.0, atol=1e-15)


# -- mistakes --------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Blowup(MultiInputSystem):
    state_names = ("x",)
    input_names = ("u",)

    def f(self, x: Tensor) -> Tensor:
        return x**2

    def G(self, x: Tensor) -> Tensor:
        return torch.zeros_like(x).unsqueeze(-1)

    def uncertain(self) -> _Blowup:
        return self


def test_mistakes() -> None:
    arm = TwoLinkArm()
    x0 = torch.zeros(2, 4, dtype=F64)
    sig = multi_sine_input(2, 0.1, arm.input_box)
    with pytest.raises(ArgumentError, match="hold"):
        simulate_multi(arm, x0, sig, 0.01, 5, hold="foh")
    with pytest.raises(ArgumentError, match="dt"):
        simulate_multi(arm, x0, sig, 0.0, 5)
    with pytest.raises(ArgumentError, match="x0"):
        simulate_multi(arm, torch.zeros(2, 3), sig, 0.01, 5)
    with pytest.raises(ArgumentError, match="steps"):
        simulate_multi(arm, x0, sig, 0.01)
    with pytest.raises(ArgumentError, match=r"u_fn\(t\) must return shape \(2, 2\)"):
        simulate_multi(arm, x0, lambda t: torch.zeros(2), 0.01, 5)
    with pytest.raises(ArgumentError, match="shape"):
        simulate_multi(arm, x0, np.zeros((2, 6, 3)), 0.01)
    with pytest.raises(ArgumentError, match="steps"):
        simulate_multi(arm, x0, np.zeros((2, 6, 2)), 0.01, steps=4)
    with pytest.raises(ArgumentError, match="zoh"):
        simulate_multi(arm, x0, np.zeros((2, 6, 2)), 0.01, hold="signal")
    with pytest.raises(ArgumentError, match="MultiInput"):
        simulate_multi(arm, x0, 3.0, 0.01, 5)  # type: ignore[arg-type]
    with pytest.raises(ArgumentError, match="one count"):
        MultiInput([ConstantInput(2), ConstantInput(3)])
    with pytest.raises(ArgumentError, match="2 values"):
        MultiInput([ConstantInput(2), ConstantInput(2)], offset=[0.0])
    with pytest.raises(ArgumentError, match="low < high"):
        multi_sine_input(2, 1.0, ((1.0,), (1.0,)))
    with pytest.raises(ArgumentError, match="no paper defaults"):
        simulate_multi_experiment(_Blowup(), trajectories=2)
    with pytest.raises(FloatingPointError, match="trajectory 1 became non-finite"):
        simulate_multi(_Blowup(), [[0.1], [50.0]], np.zeros((2, 11, 1)), 0.1)
    assert math.isfinite(simulate_multi(_Blowup(), [[0.1]], np.zeros((1, 3, 1)), 0.1).x.max())


def test_measurement_noise_leaves_the_true_states_and_has_its_variance() -> None:
    clean = simulate_multi_experiment(MixedChains(), 20, 0.5, 200.0, seed=3)
    noisy = simulate_multi_experiment(
        MixedChains(), 20, 0.5, 200.0, seed=3, measurement_noise_var=0.01
    )
    assert clean.x_measured is None and clean.measured is clean.x
    np.testing.assert_array_equal(noisy.x, clean.x)  # the same true run
    err = noisy.measured - noisy.x
    assert abs(err.mean()) < 0.003 and err.std() == pytest.approx(0.1, rel=0.03)


def test_process_noise_is_added_once_per_period() -> None:
    system, var = MixedChains(), 1e-4
    sim = simulate_multi_experiment(system, 10, 0.2, 200.0, seed=4, process_noise_var=var)
    clean = simulate_multi_experiment(system, 10, 0.2, 200.0, seed=4)
    np.testing.assert_array_equal(sim.x[:, 0], clean.x[:, 0])
    assert np.abs(sim.x - clean.x).max() > 1e-3
    # One noiseless period from every noisy state: the remainder is the noise itself.
    starts, held = sim.x[:, :-1].reshape(-1, 3), sim.u[:, :-1].reshape(-1, 1, 2)
    step = simulate_multi(system, starts, np.repeat(held, 2, axis=1), sim.dt, 1)
    kick = sim.x[:, 1:].reshape(-1, 3) - step.x[:, 1]
    assert kick.std() == pytest.approx(math.sqrt(var), rel=0.05)
    assert abs(kick.mean()) < 4 * math.sqrt(var / kick.size)  # 4 standard errors


def test_a_noisy_multi_input_dataset_records_its_noise() -> None:
    from flinn.generation import simulate_dataset

    data = simulate_dataset(
        TwoLinkArm(), 3, 0.1, 200.0, seed=0, measurement_noise_var=1e-4, process_noise_var=1e-6
    )
    generator = data.metadata["generator"]
    assert generator["measurement_noise_var"] == 1e-4
    assert generator["process_noise_var"] == 1e-6
    with pytest.raises(ArgumentError, match="finite variance"):
        simulate_multi_experiment(TwoLinkArm(), 2, 0.1, 200.0, measurement_noise_var=-1.0)
