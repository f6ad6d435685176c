"""Tests for the excitation signals: distribution, continuity, the closed-form filter, metadata."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from flinn.errors import ArgumentError
from flinn.signals import (
    ConstantInput,
    MultiSine,
    MultiSineConfig,
    SampledInput,
    signal_from_metadata,
)


def test_parameter_moments_match_the_paper():
    # 20000 signals x 3 sines of one segment: n = 60000 draws per parameter; each tolerance
    # is about 5 standard errors of the statistic (the draw is seeded, so this is not flaky).
    sig = MultiSine.sample(20000, 0.1, seed=123)
    assert sig.segments == 1
    m, w, phi = sig.amplitudes.ravel(), sig.frequencies.ravel(), sig.phases.ravel()
    n = m.size
    assert n == 60000
    assert abs(m.mean() - 1.0) < 5 * math.sqrt(1.0 / n)
    assert abs(m.var() - 1.0) < 5 * math.sqrt(2.0 / n)
    assert abs(w.mean() - 1.0) < 5 * math.sqrt(1.0 / 12.0 / n)
    assert abs(w.var() - 1.0 / 12.0) < 5 * math.sqrt((1 / 80 - 1 / 144) / n)
    assert abs(phi.mean()) < 5 * math.sqrt(math.pi**2 / 3 / n)
    pi4 = math.pi**4
    assert abs(phi.var() - math.pi**2 / 3) < 5 * math.sqrt((pi4 / 5 - pi4 / 9) / n)
    assert w.min() >= 0.5 - 1e-15 and w.max() <= 1.5 + 1e-15
    assert phi.min() >= -math.pi - 1e-15 and phi.max() <= math.pi + 1e-15


def _jumps(sig: MultiSine) -> np.ndarray:
    """|u(t_k + 1e-9) - u(t_k - 1e-9)| for every interior re-sampling instant, (count, k)."""
    tk = np.arange(1, sig.segments) * sig.config.resample_period
    after = sig.sample_at(tk + 1e-9).numpy()
    before = sig.sample_at(tk - 1e-9).numpy()
    return np.abs(after - before)


def test_filtered_signal_is_continuous_at_resampling_instants():
    sig = MultiSine.sample(200, 5.0, seed=7)
    assert sig.segments == 21
    np.testing.assert_allclose(sig.breakpoints, np.arange(1, 21) * 0.25, rtol=0, atol=1e-15)
    assert _jumps(sig).max() < 1e-6
    # The scalar-time path agrees with the vectorized one at both sides of t_1.
    for t in (0.25 - 1e-9, 0.25, 0.25 + 1e-9):
        torch.testing.assert_close(sig(t), sig.sample_at([t])[:, 0], rtol=0, atol=1e-14)


def test_unfiltered_signal_jumps_so_the_continuity_test_can_fail():
    sig = MultiSine.sample(200, 5.0, MultiSineConfig(filter_tau=0.0), seed=7)
    assert _jumps(sig).max() > 1e-1


def test_closed_form_filter_matches_a_numerical_first_order_filter():
    cfg = MultiSineConfig()
    filtered = MultiSine.sample(4, 1.3, cfg, seed=11)
    # Same draws (they do not depend on filter_tau): the raw multi-sine s(t).
    raw = MultiSine.sample(4, 1.3, MultiSineConfig(filter_tau=0.0), seed=11)
    np.testing.assert_array_equal(filtered.amplitudes, raw.amplitudes)
    tau, period = cfg.filter_tau, cfg.resample_period
    grid = np.linspace(0.0, 1.3, 131)
    expected = filtered.sample_at(grid).numpy()
    for i in range(4):
        y = filtered(0.0)[i].item()  # segment 0 starts in steady state
        got = []
        # Integrate segment by segment with segment k's parameters: s(t) jumps at t_k, which
        # an adaptive solver would otherwise have to locate.
        for k in range(filtered.segments):
            lo, hi = k * period, min((k + 1) * period, 1.3)
            a, w, p = raw.amplitudes[i, k], raw.frequencies[i, k], raw.phases[i, k]

            def rhs(t, yy, a=a, w=w, p=p):
                return (np.sum(a * np.sin(w * t + p)) - yy) / tau

            ev = np.append(grid[(grid >= lo) & (grid < hi)], hi)
            sol = solve_ivp(rhs, (lo, hi), [y], t_eval=ev, rtol=1e-12, atol=1e-14)
            assert sol.success
            got.append(sol.y[0, :-1])
            y = sol.y[0, -1]  # the filter state carries over into segment k + 1
        got.append([y])  # t = 1.3, the end of the last segment
        np.testing.assert_allclose(np.concatenate(got), expected[i], rtol=0, atol=1e-8)


def test_metadata_round_trip_is_exact():
    cfg = MultiSineConfig(n_sines=2, resample_period=0.3, filter_tau=0.02)
    sig = MultiSine.sample(5, 2.0, cfg, seed=42)
    meta = json.loads(json.dumps(sig.to_metadata()))
    assert meta["kind"] == "multisine" and meta["seed"] == 42 and meta["count"] == 5
    again = signal_from_metadata(meta)
    assert isinstance(again, MultiSine) and again.config == cfg
    times = np.linspace(0.0, 2.0, 333)
    torch.testing.assert_close(again.sample_at(times), sig.sample_at(times), rtol=0, atol=0)
    torch.testing.assert_close(again(1.234), sig(1.234), rtol=0, atol=0)


def test_different_seeds_give_different_signals():
    times = np.linspace(0.0, 2.0, 101)
    a = MultiSine.sample(3, 2.0, seed=0).sample_at(times)
    b = MultiSine.sample(3, 2.0, seed=1).sample_at(times)
    assert (a - b).abs().max() > 1e-1


def test_sample_at_matches_scalar_calls_and_shapes():
    sig = MultiSine.sample(6, 1.0, seed=3)
    times = np.linspace(-0.1, 1.2, 57)  # outside [0, duration] too: end segments extend
    table = sig.sample_at(times)
    assert table.shape == (6, 57) and table.dtype == torch.float64
    cols = torch.stack([sig(torch.tensor(t)) for t in times], dim=1)
    torch.testing.assert_close(cols, table, rtol=0, atol=1e-13)


def test_max_abs_bounds_the_signal():
    sig = MultiSine.sample(10, 2.0, seed=5)
    bound = sig.max_abs(2.0, step=1e-3)
    values = sig.sample_at(np.linspace(0.0, 2.0, 777))
    assert float(values.abs().max()) <= bound + 1e-3 * 400  # |u'| <= ~400 between grid points
    assert bound > 0.0


def test_constant_input():
    zero = ConstantInput(4)
    torch.testing.assert_close(zero(0.7), torch.zeros(4, dtype=torch.float64), rtol=0, atol=0)
    per = ConstantInput(3, [1.0, -2.0, 0.5])
    assert per.sample_at([0.0, 1.0]).shape == (3, 2)
    again = signal_from_metadata(json.loads(json.dumps(per.to_metadata())))
    torch.testing.assert_close(again(3.0), per(3.0), rtol=0, atol=0)
    torch.testing.assert_close(
        per(1.0), torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64), rtol=0, atol=0
    )


def test_sampled_input_interpolates_linearly():
    times = np.array([0.0, 0.5, 1.0])
    values = np.array([[0.0, 1.0, 3.0], [2.0, 2.0, -2.0]])
    sig = SampledInput(times, values)
    expect = torch.tensor([0.5, 2.0], dtype=torch.float64)
    torch.testing.assert_close(sig(0.25), expect, rtol=0, atol=1e-15)
    torch.testing.assert_close(sig(0.75), torch.tensor([2.0, 0.0]).double(), rtol=0, atol=1e-15)
    torch.testing.assert_close(sig(2.0), torch.tensor([3.0, -2.0]).double(), rtol=0, atol=0)
    grid = np.linspace(-0.5, 1.5, 41)
    ref = np.stack([np.interp(grid, times, v) for v in values])
    np.testing.assert_allclose(sig.sample_at(grid).numpy(), ref, rtol=0, atol=1e-14)
    again = signal_from_metadata(json.loads(json.dumps(sig.to_metadata())))
    np.testing.assert_allclose(again.sample_at(grid).numpy(), ref, rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_sines": 0}, "n_sines"),
        ({"amplitude_std": -1.0}, "amplitude_std"),
        ({"freq_low": 2.0, "freq_high": 1.0}, "freq_low"),
        ({"resample_period": 0.0}, "resample_period"),
        ({"filter_tau": -0.1}, "filter_tau"),
    ],
)
def test_bad_config_is_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MultiSineConfig(**kwargs)


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="count"):
        MultiSine.sample(0, 1.0)
    with pytest.raises(ValueError, match="duration"):
        MultiSine.sample(2, -1.0)
    with pytest.raises(ValueError, match="increasing"):
        SampledInput([0.0, 0.0], [[1.0, 2.0]])
    with pytest.raises(ValueError, match="shape"):
        SampledInput([0.0, 1.0, 2.0], [[1.0, 2.0]])
    with pytest.raises(ValueError, match="kind"):
        signal_from_metadata({"kind": "chirp"})
    with pytest.raises(ValueError, match="scalar"):
        MultiSine.sample(2, 1.0)(torch.zeros(3))


@pytest.mark.parametrize(
    "make",
    [
        lambda: MultiSineConfig(n_sines=0),
        lambda: MultiSineConfig(freq_low=2.0, freq_high=1.0),
        lambda: MultiSine.sample(0, 1.0, seed=0),
        lambda: ConstantInput(0),
        lambda: SampledInput([0.0, 0.0], np.zeros(2)),
        lambda: signal_from_metadata({"kind": "nope"}),
    ],
    ids=["n_sines", "band", "count", "constant_count", "times", "kind"],
)
def test_bad_arguments_raise_argument_error(make):
    # ArgumentError is a FlinnError (one CLI line, exit 2) and still a ValueError.
    with pytest.raises(ArgumentError) as info:
        make()
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value)


def test_the_phase_shift_arctan_is_the_c_librarys_on_every_cpu() -> None:
    """MultiSine's filter shift uses libm's correctly rounded atan, element by element: numpy's
    AVX-512 arctan differs in the last bit, which changed the paper's C2 and C3 data."""
    import math

    from flinn.signals import _atan

    x = np.random.default_rng(0).uniform(-50, 50, (7, 3, 4))
    got = _atan(x)
    assert got.dtype == np.float64 and got.shape == x.shape
    assert [float(v) for v in got.ravel()] == [math.atan(v) for v in x.ravel()]
