"""Simulated experiments: a system, the paper's excitation and batched integration -> Dataset.

One maker, :func:`simulate_experiment`, draws an experiment the paper's way (random initial
states, multi-sine inputs, noise) and returns everything a simulation knows;
:func:`simulate_dataset` is its dataset alone, what a user would have logged.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from .data import Dataset
from .errors import ArgumentError
from .memory_budget import require_fits, trajectory_bytes
from .signals import ConstantInput, InputSignal, MultiSine, MultiSineConfig
from .simulate import MultiInput, Simulation, multi_sine_input, sampling_periods, simulate
from .systems import ControlAffineSystem

__all__ = ["Experiment", "simulate_dataset", "simulate_experiment"]


@dataclass(frozen=True)
class Experiment:
    """One simulated experiment.

    Attributes:
        dataset: the logged data (measured states, inputs, metadata that rebuilds the input).
        simulation: the true states as well as the measured ones.
        signal: the continuous-time input that drove it, ``signal(t) -> (N,)`` for one input,
            a :class:`~flinn.simulate.MultiInput` ``(N, m)`` for m inputs.
    """

    dataset: Dataset
    simulation: Simulation
    signal: InputSignal | MultiInput


def simulate_experiment(
    system: ControlAffineSystem,
    trajectories: int | None = None,
    duration: float | None = None,
    rate: float | None = None,
    seed: int = 0,
    excitation: MultiSineConfig | None = None,
    zero_input: bool = False,
    substeps: int = 10,
    measurement_noise_var: float = 0.0,
    process_noise_var: float = 0.0,
    progress: bool = False,
    *,
    hold: str | None = None,
) -> Experiment:
    """Simulate ``trajectories`` runs of ``duration`` s sampled at ``rate`` Hz.

    Unset sizes take the paper's values for the system (``system.paper``). Initial states are
    uniform on ``system.initial_box``; inputs are the paper's filtered multi-sine
    (``excitation``, default :class:`~flinn.signals.MultiSineConfig`), or u = 0 with
    ``zero_input`` (zero-input data for two-stage training). Three sub-seeds (initial states,
    excitation, noise) are spawned from ``numpy.random.SeedSequence(seed)``, so the whole
    experiment is re-created from ``seed`` and the arguments; the dataset's metadata records
    them. The dataset holds the measured states (true states plus measurement noise).
    Noise and ``substeps`` are as in :func:`flinn.simulate.simulate`.

    A system with m >= 2 inputs gets one independent multi-sine per input on its
    ``input_box`` (:func:`flinn.simulate.multi_sine_input`, the same seeds), held over each
    sampling period (``hold = "zoh"`` unless ``hold`` says otherwise, recorded in the
    metadata); its zero-input data are not supported yet.
    """
    trajectories, duration, rate = _sizes(system, trajectories, duration, rate)
    steps = sampling_periods(duration, 1.0 / rate)
    init_seq, excite_seq, noise_seq = np.random.SeedSequence(seed).spawn(3)
    gen = torch.Generator().manual_seed(int(init_seq.generate_state(1, np.uint64)[0]))
    x0 = system.sample_initial_states(trajectories, gen, dtype=torch.float64)
    excite_seed = int(excite_seq.generate_state(1)[0])
    signal = _excitation(system, trajectories, steps / rate, excitation, zero_input, excite_seed)
    sim = simulate(
        system,
        x0,
        signal,
        1.0 / rate,
        steps,
        substeps=substeps,
        measurement_noise_var=measurement_noise_var,
        process_noise_var=process_noise_var,
        seed=int(noise_seq.generate_state(1)[0]),
        progress=progress,
        hold=hold,
    )
    metadata = {
        "generator": {
            "system_parameters": asdict(system) if hasattr(system, "__dataclass_fields__") else {},
            "seed": seed,
            "substeps": substeps,
            # One input's data were made with the signal hold: not recorded (the metadata of
            # m = 1 stays what it was).
            **({"hold": sim.hold} if system.m > 1 or sim.hold != "signal" else {}),
            "measurement_noise_var": measurement_noise_var,
            "process_noise_var": process_noise_var,
        },
        "excitation": signal.to_metadata(),
    }
    dataset = Dataset(
        sim.x_measured,
        sim.u,
        dt=1.0 / rate,
        system=system.name or None,
        state_names=system.state_names,
        metadata=metadata,
    )
    return Experiment(dataset=dataset, simulation=sim, signal=signal)


def _excitation(
    system: ControlAffineSystem,
    trajectories: int,
    seconds: float,
    excitation: MultiSineConfig | None,
    zero_input: bool,
    seed: int,
) -> InputSignal | MultiInput:
    """The input of each trajectory: u = 0 (``zero_input``, one input only), the paper's
    multi-sine (one input), or one multi-sine per input on ``system.input_box``."""
    if zero_input and system.m > 1:
        raise ArgumentError(
            f"zero-input data of multi-input systems ({system.name or type(system).__name__}) "
            "are not supported yet"
        )
    if zero_input:
        return ConstantInput(trajectories, 0.0)
    if system.m > 1:
        return multi_sine_input(trajectories, seconds, system.input_box, excitation, seed=seed)
    return MultiSine.sample(trajectories, seconds, excitation or MultiSineConfig(), seed=seed)


def simulate_dataset(
    system: ControlAffineSystem,
    trajectories: int | None = None,
    duration: float | None = None,
    rate: float | None = None,
    **options: Any,
) -> Dataset:
    """The dataset of :func:`simulate_experiment`: what a user would log.

    ``options`` are :func:`simulate_experiment`'s other arguments by keyword (``seed``,
    ``excitation``, ``zero_input``, ``substeps``, the noise variances, ``progress``, ``hold``).
    """
    if None not in (trajectories, duration, rate) or getattr(system, "paper", None) is not None:
        # Before any work, with the paper's sizes for those not given.
        _check_memory(system, *_sizes(system, trajectories, duration, rate))
    return simulate_experiment(system, trajectories, duration, rate, **options).dataset


def _check_memory(system: Any, trajectories: int, duration: float, rate: float) -> None:
    """ArgumentError for a request whose arrays alone would take over half this machine's
    memory (the states, inputs and times in float64, kept about three times over)."""
    if not (math.isfinite(duration) and duration > 0):
        raise ArgumentError(f"duration must be a positive number of seconds, got {duration}")
    width = int(system.n) + int(getattr(system, "m", 1)) + 1
    samples = trajectories * (duration * rate + 1.0)
    require_fits(
        trajectory_bytes(trajectories, duration, 1.0 / rate, width),
        f"{trajectories} trajectories of {duration:g} s at {rate:g} Hz ({samples:.3g} samples)",
        "simulate fewer, shorter or slower",
    )


def _sizes(
    system: ControlAffineSystem,
    trajectories: int | None,
    duration: float | None,
    rate: float | None,
) -> tuple[int, float, float]:
    """Trajectory count, duration (s) and rate (Hz): the given ones, else the paper's."""
    defaults = system.paper
    if defaults is None and None in (trajectories, duration, rate):
        raise ArgumentError(
            f"system {system.name or type(system).__name__!r} has no paper defaults: "
            "give trajectories, duration and rate"
        )
    trajectories = trajectories if trajectories is not None else defaults.trajectories
    duration = duration if duration is not None else defaults.duration
    rate = rate if rate is not None else defaults.rate
    if isinstance(trajectories, bool) or not isinstance(trajectories, (int, np.integer)):
        raise ArgumentError(f"trajectories must be a positive integer, got {trajectories!r}")
    if trajectories < 1:
        raise ArgumentError(f"trajectories must be >= 1, got {trajectories}")
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ArgumentError(f"rate must be a positive number of Hz, got {rate}")
    return int(trajectories), float(duration), float(rate)
