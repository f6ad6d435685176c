"""Simulated datasets: a system, the paper's excitation and batched integration -> Dataset."""

from __future__ import annotations

from dataclasses import asdict

from .data import Dataset
from .errors import ArgumentError
from .signals import InputSignal, MultiSineConfig
from .simulate import Simulation, generate
from .systems import ControlAffineSystem

__all__ = ["simulate_dataset", "simulate_with_truth"]


def simulate_dataset(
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
) -> Dataset:
    """Simulate ``trajectories`` runs of ``duration`` s sampled at ``rate`` Hz into a Dataset.

    Unset sizes take the paper's values for the system (``system.paper``). Initial states are
    uniform on ``system.initial_box``; inputs are the paper's filtered multi-sine. The
    dataset's metadata records the generator (system parameters, excitation seed and
    configuration, noise), so the exact continuous-time input can be rebuilt later.
    The stored states are the measured ones (true states plus measurement noise, if any).
    ``zero_input=True`` applies u = 0 instead (zero-input data for two-stage training).
    """
    return simulate_with_truth(
        system,
        trajectories,
        duration,
        rate,
        seed,
        excitation,
        zero_input,
        substeps,
        measurement_noise_var,
        process_noise_var,
        progress,
    )[0]


def simulate_with_truth(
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
) -> tuple[Dataset, Simulation, InputSignal]:
    """:func:`simulate_dataset`, also returning what only a simulation knows: the
    :class:`~flinn.simulate.Simulation` (true states) and the input signal."""
    defaults = system.paper
    if defaults is None and None in (trajectories, duration, rate):
        raise ArgumentError(
            f"system {system.name or type(system).__name__!r} has no paper defaults: "
            "give trajectories, duration and rate"
        )
    trajectories = trajectories if trajectories is not None else defaults.trajectories
    duration = duration if duration is not None else defaults.duration
    rate = rate if rate is not None else defaults.rate
    excitation = None if zero_input else (excitation or MultiSineConfig())
    sim, signal = generate(
        system,
        trajectories=trajectories,
        duration=duration,
        rate=rate,
        seed=seed,
        excitation=excitation,
        substeps=substeps,
        measurement_noise_var=measurement_noise_var,
        process_noise_var=process_noise_var,
        progress=progress,
    )
    params = asdict(system) if hasattr(system, "__dataclass_fields__") else {}
    metadata = {
        "generator": {
            "system_parameters": params,
            "seed": seed,
            "substeps": substeps,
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
    return dataset, sim, signal
