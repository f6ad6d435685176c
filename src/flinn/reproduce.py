"""``flinn reproduce``: the paper's section IV-V studies for one system, into a report folder."""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._version import __version__
from .data import Dataset
from .errors import FlinnError
from .evaluation.closed_loop import closed_loop_study, plot_closed_loop
from .evaluation.evaluate import evaluate_model
from .evaluation.metrics import DEFAULT_HORIZONS, ErrorStats
from .evaluation.noise import NOISE_KINDS, compare_under_noise, noisy_set
from .evaluation.plots import plot_dataset, plot_error_curves, plot_single_step
from .evaluation.prediction import single_step_on_box
from .evaluation.report import write_report
from .evaluation.single_step import single_step_slice
from .generation import simulate_dataset
from .models import FLNet
from .systems import ControlAffineSystem, get_system
from .training import FitResult, RunFolder, TrainConfig, fit, load_run
from .training.recipes import default_config

__all__ = ["BUDGETS", "Budget", "reproduce"]


@dataclass(frozen=True)
class Budget:
    """How long each training may run (minutes of wall clock on this machine).

    Attributes:
        name: "quick" or "paper".
        main_minutes: the main model's training.
        study_minutes: each extra training of the studies (L4, two-stage, noise).
        description: one line for the report.
        test_trajectories: fresh test trajectories (the paper's 50).
        train_trajectories, duration: override the paper's data sizes (tests use this).
    """

    name: str
    main_minutes: dict[str, float]
    study_minutes: float
    description: str
    test_trajectories: int = 50
    train_trajectories: int | None = None
    duration: float | None = None


BUDGETS = {
    "quick": Budget(
        "quick",
        {"c1": 1.0, "c2": 3.0, "c3": 3.0},
        0.5,
        "QUICK budget: minutes of training per model, a first look at the method - not the "
        "paper's full training; numbers improve with --budget paper",
    ),
    "paper": Budget(
        "paper",
        {"c1": 10.0, "c2": 15.0, "c3": 15.0},
        6.0,
        "PAPER budget: the paper's data sizes and a full training (wall-clock capped)",
    ),
}

#: The studies the paper runs on C1 only; other systems get the long-horizon comparison.
C1_STUDIES = ("noise", "l4", "two-stage", "closed-loop")
NOISE_VARIANCE = 0.05
TEST_SEED = 1000
L4_WEIGHT = 0.1
CLOSED_LOOP_SECONDS = 4.0


def _stats_json(stats: ErrorStats) -> dict[str, Any]:
    return {
        "mean_abs_error": stats.mean_abs_error.tolist(),
        "std_abs_error": stats.std_abs_error.tolist(),
    }


def _ratio(a: dict[str, Any], b: dict[str, Any]) -> list[list[float | None]]:
    """Element-wise ratio of two mean-error tables (None where the second is 0)."""
    num, den = np.asarray(a["mean_abs_error"]), np.asarray(b["mean_abs_error"])
    return [
        [float(x / y) if y > 0 else None for x, y in zip(rn, rd, strict=True)]
        for rn, rd in zip(num, den, strict=True)
    ]


def _compare(first: str, a: dict[str, Any], second: str, b: dict[str, Any]) -> dict[str, Any]:
    """Two error tables and their ratio, as metrics.json stores every comparison."""
    return {first: a, second: b, f"ratio_{first}_to_{second}": _ratio(a, b)}


def _eigenvalues(model: FLNet) -> list[list[float]]:
    eig = np.linalg.eigvals(model.state_space().A)
    eig = eig[np.argsort(-np.abs(eig))]
    return [[float(e.real), float(e.imag)] for e in eig]


def _last_losses(result: FitResult) -> dict[str, float]:
    row = result.history[-1] if result.history else {}
    return {k: float(row[k]) for k in ("total", "l1", "l2", "l3", "l4") if k in row}


class _Reproduction:
    """The state of one reproduction: folders, data, logging."""

    def __init__(
        self,
        system: ControlAffineSystem,
        budget: Budget,
        out: Path,
        say: Callable[[str], None],
        device: str,
    ) -> None:
        self.system, self.budget, self.out, self.say, self.device = (
            system,
            budget,
            out,
            say,
            device,
        )
        self.figures: dict[str, str] = {}
        self.metrics: dict[str, Any] = {}
        # The data sizes of this reproduction: the paper's, unless the budget overrides them.
        self.paper = dataclasses.replace(
            system.paper,
            trajectories=budget.train_trajectories or system.paper.trajectories,
            duration=budget.duration or system.paper.duration,
        )
        self._reference: FitResult | None = None

    def figure(self, key: str, paths: list[Path]) -> None:
        png = next(p for p in paths if p.suffix == ".png")
        self.figures[key] = str(png.relative_to(self.out))

    def config(self, minutes: float, **changes: Any) -> TrainConfig:
        base = default_config(self.system.name)
        return base.replace(max_minutes=minutes, **changes)

    def train(
        self, name: str, data: Dataset, config: TrainConfig, zero_input: Dataset | None = None
    ) -> FitResult:
        self.say(
            f"[{self.system.name}] training '{name}' "
            f"({config.max_minutes:g} min budget, {config.strategy})"
        )
        return fit(
            data,
            config,
            self.out / "runs" / name,
            zero_input=zero_input,
            default_state_weights=self.paper.state_weights,
            device=self.device,
        )

    def reference(self, train: Dataset) -> FitResult:
        """Joint training without L4 at the study budget: the L4 and two-stage reference."""
        if self._reference is None:
            self._reference = self.train("joint", train, self.config(self.budget.study_minutes))
        return self._reference

    def simulate(self, trajectories: int, seed: int, **kw: Any) -> Dataset:
        return simulate_dataset(
            self.system,
            trajectories=trajectories,
            seed=seed,
            duration=self.paper.duration,
            rate=self.paper.rate,
            **kw,
        )


def reproduce(
    system_name: str,
    budget: str | Budget = "quick",
    out: str | Path | None = None,
    model_run: str | Path | None = None,
    studies: tuple[str, ...] | None = None,
    device: str = "auto",
    log: Callable[[str], None] | None = None,
) -> Path:
    """Run one system's reproduction; returns the report folder.

    Args:
        system_name: "c1", "c2" or "c3".
        budget: "quick" (minutes) or "paper" (full trainings), see :data:`BUDGETS`, or a
            :class:`Budget`.
        out: report folder (default: ``reports/<system>-<budget>-<date>``).
        model_run: reuse this trained run folder for the main model instead of training.
        studies: extra studies to run (default: all of :data:`C1_STUDIES` on C1, none
            elsewhere, as in the paper).
        device: "auto", "cpu" or "cuda".
    """
    say = log or (lambda msg: print(msg, file=sys.stderr))
    if isinstance(budget, str) and budget not in BUDGETS:
        raise FlinnError(f"budget must be one of {sorted(BUDGETS)}, got {budget!r}")
    system = get_system(system_name)
    if system.paper is None:
        raise FlinnError(f"{system_name} has no paper set-up to reproduce")
    plan = BUDGETS[budget] if isinstance(budget, str) else budget
    stamp = time.strftime("%Y%m%d-%H%M%S")
    folder = Path(out) if out else Path("reports") / f"{system.name}-{plan.name}-{stamp}"
    folder.mkdir(parents=True, exist_ok=True)
    say(f"report folder: {folder}")
    studies = studies if studies is not None else (C1_STUDIES if system.name == "c1" else ())
    rep = _Reproduction(system, plan, folder, say, device)
    started = time.perf_counter()
    paper = rep.paper
    names, units = list(system.state_names), list(system.state_units)

    # -- data: the paper's training set, and fresh test trajectories (other seeds) ---------
    if model_run is not None:
        source = Path(model_run)
        main_model = load_run(source).model
        train = Dataset.load(source / "data.npz") if (source / "data.npz").is_file() else None
        main_result = None
        say(f"[{system.name}] reusing the trained model in {source}")
    else:
        train = rep.simulate(paper.trajectories, seed=0, progress=True)
        main_result = rep.train("main", train, rep.config(plan.main_minutes[system.name]))
        # Kept with the run, so that `--model` can reuse it with its data.
        train.save(RunFolder(main_result.run_dir).data)
        main_model = main_result.model
    test = rep.simulate(plan.test_trajectories, seed=TEST_SEED, progress=True)
    horizons = [h for h in DEFAULT_HORIZONS if h <= paper.duration + 1e-9]
    rep.metrics.update(
        {
            "system": system.name,
            "budget": plan.name,
            "budget_description": plan.description,
            "flinn_version": __version__,
            "threads": torch.get_num_threads(),
            "device": str(next(main_model.parameters()).device),
            "state_names": names,
            "horizons": horizons,
            "data": {
                "train": None
                if train is None
                else {
                    "trajectories": train.num_trajectories,
                    "duration_s": paper.duration,
                    "rate_hz": paper.rate,
                    "samples": train.num_samples,
                    "seed": 0,
                },
                "test": {
                    "trajectories": test.num_trajectories,
                    "duration_s": paper.duration,
                    "rate_hz": paper.rate,
                    "samples": test.num_samples,
                    "seed": TEST_SEED,
                },
            },
        }
    )
    rep.metrics["training"] = _training_json(main_result, main_model, model_run)
    if train is not None:
        rep.figure(
            "training_data",
            plot_dataset(
                train,
                folder / "figures" / "training_data",
                state_units=units,
                title=f"{system.name.upper()}: first 5 of {train.num_trajectories} training "
                "trajectories (multi-sine input)",
            ),
        )

    # -- long horizon (Figs. 4-6) and single step (Fig. 3) ----------------------------------
    say(f"[{system.name}] long-horizon evaluation on {plan.test_trajectories} test trajectories")
    ev = evaluate_model(main_model, test, system, horizons)
    u_max = float(np.abs(test.u).max())
    box = single_step_on_box(main_model, system, u_max=u_max, seed=1)
    box_err = np.abs(box[2] - box[3])
    rep.metrics["long_horizon"] = {
        **_compare("learned", _stats_json(ev.learned), "analytic", _stats_json(ev.analytic.stats)),
        "analytic_model": "uncertain",
        "analytic_unconverged_samples": ev.analytic.unconverged,
        # evaluate_analytic's "auto": adaptive where f and g are smooth.
        "analytic_integrator": "adaptive DOP853, rtol 1e-10"
        if system.smooth
        else "fixed-step RK4, 20 sub-steps per sample: the friction is discontinuous",
    }
    rep.metrics["single_step"] = {
        "test_trajectories": {
            "mean_abs_error": ev.single_step.mean.tolist(),
            "samples": ev.single_step.count,
        },
        "initial_box": {
            "mean_abs_error": box_err.mean(axis=0).tolist(),
            "samples": int(box_err.shape[0]),
        },
    }
    rep.figure(
        "long_horizon",
        plot_error_curves(
            {"learned": ev.learned_curve, "analytic": ev.analytic.curve},
            names,
            folder / "figures" / "long_horizon",
            units,
            title=f"{system.name.upper()}: |x_hat - x| on {plan.test_trajectories} test "
            "trajectories (mean, ±1 std) - learned vs analytic (uncertain model)",
        ),
    )
    slices = [
        single_step_slice(main_model, system, 0, 1, u_max=u_max),
        single_step_slice(main_model, system, 1, 0, u_max=u_max),
    ]
    rep.figure(
        "single_step",
        plot_single_step(
            slices,
            names,
            folder / "figures" / "single_step",
            units,
            title=f"{system.name.upper()}: single-step error on the training box "
            "(other states 0, random u)",
        ),
    )

    if "noise" in studies:
        rep.metrics["noise"] = _noise_study(rep, horizons)
    if "l4" in studies:
        rep.metrics["l4"] = _l4_study(rep, train, test, horizons)
    if "two-stage" in studies:
        rep.metrics["two_stage"] = _two_stage_study(rep, train, test, horizons)
    if "closed-loop" in studies:
        rep.metrics["closed_loop"] = _closed_loop(rep, main_model)
    rep.metrics["wall_time_s"] = time.perf_counter() - started
    rep.metrics["figures"] = rep.figures
    write_report(folder, rep.metrics)
    say(
        f"[{system.name}] report written to {folder / 'report.md'} "
        f"({rep.metrics['wall_time_s'] / 60:.1f} min)"
    )
    return folder


def _training_json(result: FitResult | None, model: FLNet, model_run: Any) -> dict[str, Any]:
    out: dict[str, Any] = {
        "eigenvalues_A": _eigenvalues(model),
        "model_config": dataclasses.asdict(model.config),
    }
    if result is None:
        # A reused run: its own summary and metrics log say how it was trained.
        folder = RunFolder(Path(model_run))
        summary, history = folder.read_summary(), folder.read_metrics()
        out["reused_run"] = str(model_run)
        if "seconds" in summary and history:
            out.update(
                {
                    "run": str(model_run),
                    "seconds": summary["seconds"],
                    "epochs": summary["epochs_run"],
                    "stopped": summary["stopped"],
                    "initial_validation_error": summary["initial_validation_error"],
                    "best_validation_error": summary["best_validation_error"],
                    "final_losses": {
                        k: float(history[-1][k]) for k in ("total", "l1", "l2", "l3", "l4")
                    },
                }
            )
        return out
    out.update(
        {
            "run": str(result.run_dir),
            "seconds": result.seconds,
            "epochs": len(result.history),
            "stopped": result.stopped,
            "initial_validation_error": result.initial_validation_error,
            "best_validation_error": result.best_validation_error,
            "final_losses": _last_losses(result),
        }
    )
    return out


def _noise_study(rep: _Reproduction, horizons: list[float]) -> dict[str, Any]:
    out: dict[str, Any] = {"variance": NOISE_VARIANCE}
    paper = rep.paper
    for kind in NOISE_KINDS:
        train = noisy_set(
            rep.system,
            kind,
            NOISE_VARIANCE,
            paper.trajectories,
            paper.duration,
            paper.rate,
            seed=10 + NOISE_KINDS.index(kind),
        )
        test = noisy_set(
            rep.system,
            kind,
            NOISE_VARIANCE,
            rep.budget.test_trajectories,
            paper.duration,
            paper.rate,
            seed=TEST_SEED + 10 + NOISE_KINDS.index(kind),
        )
        result = rep.train(f"noise-{kind}", train.dataset, rep.config(rep.budget.study_minutes))
        cmp = compare_under_noise(result.model, rep.system, test, horizons)
        out[kind] = {
            **_compare("learned", _stats_json(cmp.learned), "analytic", _stats_json(cmp.analytic)),
            "analytic_model": "exact",
            "training_seconds": result.seconds,
        }
        rep.figure(
            f"noise_{kind}",
            plot_error_curves(
                {"learned": cmp.learned_curve, "analytic": cmp.analytic_curve},
                list(rep.system.state_names),
                rep.out / "figures" / f"noise_{kind}",
                list(rep.system.state_units),
                title=f"{rep.system.name.upper()}: {kind} noise (variance {NOISE_VARIANCE}), "
                "error against the true state; analytic with the exact model",
            ),
        )
    return out


def _evaluate(model: FLNet, test: Dataset, horizons: list[float]) -> dict[str, Any]:
    return _stats_json(evaluate_model(model, test, None, horizons).learned)


def _l4_study(
    rep: _Reproduction, train: Dataset | None, test: Dataset, horizons: list[float]
) -> dict[str, Any]:
    if train is None:
        raise FlinnError("the L4 study needs the main run's training data (data.npz)")
    minutes = rep.budget.study_minutes
    # Same seed, data and budget for both, so only a4 differs.
    without = rep.reference(train)
    base = rep.config(minutes)
    with_l4 = rep.train(
        "l4-with", train, base.replace(loss=dataclasses.replace(base.loss, a4=L4_WEIGHT))
    )
    ev_with = evaluate_model(with_l4.model, test, None, horizons)
    ev_without = evaluate_model(without.model, test, None, horizons)
    rep.figure(
        "l4",
        plot_error_curves(
            {"with L4": ev_with.learned_curve, "without L4": ev_without.learned_curve},
            list(rep.system.state_names),
            rep.out / "figures" / "l4",
            list(rep.system.state_units),
            title=f"{rep.system.name.upper()}: learned model trained with L4 (a4 = {L4_WEIGHT})"
            " and without, same data, seed and budget",
        ),
    )
    cmp = _compare("with", _stats_json(ev_with.learned), "without", _stats_json(ev_without.learned))
    return {
        "a4": L4_WEIGHT,
        "eigenvalues_A_with": _eigenvalues(with_l4.model),
        "eigenvalues_A_without": _eigenvalues(without.model),
        **cmp,
    }


def _two_stage_study(
    rep: _Reproduction, train: Dataset | None, test: Dataset, horizons: list[float]
) -> dict[str, Any]:
    if train is None:
        raise FlinnError("the two-stage study needs the main run's training data (data.npz)")
    minutes = rep.budget.study_minutes
    paper = rep.paper
    zero = rep.simulate(paper.trajectories, seed=7919, zero_input=True)
    joint = rep.reference(train)
    staged = rep.train("two-stage", train, rep.config(minutes, strategy="two-stage"), zero)
    return {
        **_compare(
            "two_stage",
            _evaluate(staged.model, test, horizons),
            "joint",
            _evaluate(joint.model, test, horizons),
        ),
        "zero_input_trajectories": zero.num_trajectories,
    }


def _closed_loop(rep: _Reproduction, model: FLNet) -> dict[str, Any]:
    system = rep.system
    x_eq = np.zeros(system.n)
    poles_s = -10.0 * (1.0 + 0.2 * np.arange(system.n))  # continuous-time, 1/s
    from .feedback import poles_from_continuous

    poles = poles_from_continuous(poles_s, model.dt)
    low, high = (np.asarray(b) for b in system.initial_box)
    x0 = np.random.default_rng(5).uniform(0.5 * low, 0.5 * high, size=(6, system.n))
    # The ball: 5 % of the largest half-width of the training box (0.5 for C1's +-10).
    radius = 0.05 * float(np.max(high - low) / 2)
    out: dict[str, Any] = {
        "x_eq": x_eq.tolist(),
        "poles_continuous": poles_s.tolist(),
        "poles_discrete": np.real(poles).tolist(),
        "radius": radius,
        "duration_s": CLOSED_LOOP_SECONDS,
        "initial_states": x0.tolist(),
    }
    # Runs that blow up are marked (NaN from then on, never converged) so the others show.
    study = closed_loop_study(
        model,
        system,
        x_eq,
        poles,
        x0,
        duration=CLOSED_LOOP_SECONDS,
        radius=radius,
        on_blowup="mark",
    )
    out["diverged_v0"] = study.before.diverged.tolist()
    out["diverged_K"] = study.after.diverged.tolist()
    # JSON has no infinity: a run that never settles is recorded as null.
    out["convergence_time_v0_s"] = [
        None if np.isinf(t) else float(t) for t in study.convergence_before
    ]
    out["convergence_time_K_s"] = [
        None if np.isinf(t) else float(t) for t in study.convergence_after
    ]
    out["K"] = study.K.tolist()
    rep.figure(
        "closed_loop",
        plot_closed_loop(
            study,
            list(system.state_names),
            rep.out / "figures" / "closed_loop",
            list(system.state_units),
        ),
    )
    return out
