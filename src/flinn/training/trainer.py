"""Training (Algorithm 1 with Adam): one explicit loop, checkpoints, resume, divergence guard."""

from __future__ import annotations

import copy
import hashlib
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..data import Dataset
from ..errors import DataError, FlinnError, TrainingDiverged
from ..losses import LossWeights, eps3_from_inputs, flinn_loss
from ..models import FLNet
from ..runtime import resolve_device
from .checkpoint import load_checkpoint, save_checkpoint
from .config import TrainConfig, load_config, save_config
from .run_folder import RunFolder
from .windows import WindowSampler

__all__ = ["FitResult", "dataset_fingerprint", "fit"]

#: Consecutive non-finite steps (each followed by a restore and a halved learning rate)
#: after which training gives up; an epoch without a single finite step also ends it.
MAX_BAD_STEPS = 5


@dataclass(frozen=True)
class FitResult:
    """The outcome of :func:`fit`.

    Attributes:
        model: the best model (lowest validation error), in eval mode.
        run_dir: the run folder, or None when training ran without one.
        history: one dict per epoch (the rows of ``metrics.jsonl``).
        best_epoch: 0-based epoch of the best model.
        best_validation_error: its validation error (mean |x_hat - x| / std_x).
        initial_validation_error: the validation error before the first step.
        stopped: why training ended: "epochs", "early-stop", "time-budget", "interrupted".
        seconds: training wall time, summed over resumed sessions.
    """

    model: FLNet
    run_dir: Path | None
    history: list[dict[str, Any]]
    best_epoch: int
    best_validation_error: float
    initial_validation_error: float
    stopped: str
    seconds: float


def dataset_fingerprint(dataset: Dataset) -> str:
    """SHA-256 of a dataset's arrays and sampling period (to check a resume uses the same data)."""
    h = hashlib.sha256()
    h.update(np.float64(dataset.dt).tobytes())
    for traj in dataset:
        h.update(np.ascontiguousarray(traj.x).tobytes())
        h.update(np.ascontiguousarray(traj.u).tobytes())
    return h.hexdigest()


def _validation_windows(
    dataset: Dataset, horizon: float | None, dtype: torch.dtype, device: torch.device
) -> tuple[Tensor, Tensor]:
    """Open-loop validation batch: the first H+1 samples of every validation trajectory."""
    steps = int(dataset.lengths.min()) - 1
    if horizon is not None:
        steps = min(steps, max(1, int(round(horizon / dataset.dt))))
    x = np.stack([t.x[: steps + 1] for t in dataset])
    u = np.stack([t.u[: steps + 1] for t in dataset])
    return (
        torch.as_tensor(x, dtype=dtype, device=device),
        torch.as_tensor(u, dtype=dtype, device=device),
    )


def _validation_error(model: FLNet, x: Tensor, u: Tensor, chunk: int = 64) -> float:
    """Mean over trajectories, steps and states of |x_hat - x| / std_x (scale-free)."""
    total, count = 0.0, 0
    with torch.no_grad():
        for start in range(0, x.shape[0], chunk):
            xb, ub = x[start : start + chunk], u[start : start + chunk]
            err = (model.predict(xb, ub) - xb[:, 1:]).abs() / model.x_norm.std
            if not torch.isfinite(err).all():
                return math.inf
            total += float(err.sum())
            count += err.numel()
    return total / count


def _state_weights(config: TrainConfig, model: FLNet, default: tuple[float, ...] | None) -> Tensor:
    weights = config.state_weights if config.state_weights is not None else default
    w = torch.ones(model.n) if weights is None else torch.tensor(weights, dtype=torch.float64)
    if w.shape != (model.n,):
        raise FlinnError(f"state_weights must have {model.n} entries, got {len(w)}")
    if config.normalize_loss:
        w = w / model.x_norm.std.detach().cpu().double() ** 2
    return w


def _trainable(model: FLNet, stage: str) -> list[torch.nn.Parameter]:
    """Parameters updated in a stage of the two-stage strategy (all of them when joint)."""
    if stage == "stage1":  # gamma, phi, A, B on zero-input data; beta plays no part
        return [p for name, p in model.named_parameters() if not name.startswith("beta_net.")]
    if stage == "stage2":  # gamma fixed
        return [p for name, p in model.named_parameters() if not name.startswith("alpha_net.")]
    return list(model.parameters())


def _make_optimizer(
    model: FLNet, stage: str, lr: float, config: TrainConfig
) -> tuple[torch.optim.Adam, torch.optim.lr_scheduler.ReduceLROnPlateau]:
    optimizer = torch.optim.Adam(_trainable(model, stage), lr=lr)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer,
        factor=config.plateau_factor,
        patience=config.plateau_patience,
        min_lr=config.min_learning_rate,
    )
    return optimizer, scheduler


def _stage_of(config: TrainConfig, epoch: int, seconds: float = 0.0) -> str:
    """The strategy's stage for an epoch: stage 1 takes ``stage1_fraction`` of the epochs
    and, under a time budget, of the budget too (whichever ends first)."""
    if config.strategy == "joint":
        return "joint"
    if epoch >= int(round(config.stage1_fraction * config.epochs)):
        return "stage2"
    if (
        config.max_minutes is not None
        and seconds >= config.stage1_fraction * config.max_minutes * 60
    ):
        return "stage2"
    return "stage1"


def fit(
    dataset: Dataset,
    config: TrainConfig | None = None,
    run_dir: str | Path | None = None,
    *,
    resume: bool = False,
    zero_input: Dataset | None = None,
    default_state_weights: tuple[float, ...] | None = None,
    device: str = "auto",
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> FitResult:
    """Learn a feedback linearization of the system behind ``dataset``.

    Args:
        dataset: training trajectories (dense or ragged); a share is held out for validation.
        config: the training configuration (default :class:`TrainConfig`). Ignored when
            resuming: the run folder's ``config.toml`` is used.
        run_dir: run folder for config, metrics, checkpoints and summary (None: none written,
            no resume possible).
        resume: continue from ``run_dir``'s last checkpoint; with the same data the loss
            curve continues exactly as if never interrupted.
        zero_input: zero-input trajectories for stage 1 of the two-stage strategy.
        default_state_weights: L1 weights when the config sets none (e.g. the system's).
        device: "auto" (CUDA when present), "cpu" or "cuda".
        progress: show a progress bar with loss and ETA on stderr.
        log: where to send one-line messages (default: stderr).

    Ctrl-C stops after saving nothing partial: ``last.safetensors`` holds the last finished
    epoch, so ``resume`` continues from there.
    """
    say = log or (lambda msg: print(msg, file=sys.stderr))
    folder = RunFolder(Path(run_dir)) if run_dir is not None else None
    if resume:
        if folder is None or not folder.last.is_file():
            raise FlinnError(f"cannot resume: {run_dir} holds no last.safetensors checkpoint")
        config = load_config(folder.config)
    config = config or TrainConfig()
    dev = resolve_device(device)
    dtype = config.model.torch_dtype
    if dataset.num_trajectories < 2:
        raise DataError("training needs at least 2 trajectories (one is held out for validation)")
    if config.strategy == "two-stage":
        if zero_input is None:
            raise FlinnError(
                "the two-stage strategy needs zero-input trajectories (Remark 3): pass "
                "zero_input data, or train with --system so flinn can simulate them"
            )
        zero_input.check_compatible(n=dataset.n, dt=dataset.dt)
    train_set, val_set = dataset.split(config.validation_fraction, config.seed)

    # Initial weights from the seed, without touching the caller's global RNG.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = FLNet(dataset.n, dataset.dt, config.model)
    flat_x = np.concatenate([t.x for t in train_set])
    flat_u = np.concatenate([t.u for t in train_set])
    model.from_data_statistics(torch.as_tensor(flat_x), torch.as_tensor(flat_u))
    model.to(dev)
    eps3 = config.eps3 or eps3_from_inputs(model, torch.as_tensor(flat_u))
    weights = _state_weights(config, model, default_state_weights)
    sampler = WindowSampler(train_set, dtype=dtype, device=dev)
    zero_sampler = WindowSampler(zero_input, dtype=dtype, device=dev) if zero_input else None
    x_val, u_val = _validation_windows(val_set, config.validation_horizon, dtype, dev)
    fingerprint = dataset_fingerprint(dataset)
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 1]))

    stage = _stage_of(config, 0)
    optimizer, scheduler = _make_optimizer(model, stage, config.learning_rate, config)
    start_epoch, best_val, best_epoch, bad_epochs, seconds = 0, math.inf, -1, 0, 0.0
    best_state = copy.deepcopy(model.state_dict())
    info_base = {
        "state_names": list(dataset.state_names),
        "system": dataset.system,
        "eps3": eps3,
        "data_fingerprint": fingerprint,
    }

    if resume:
        ckpt = load_checkpoint(folder.last, device=dev, expect_n=dataset.n)
        info = ckpt.info
        if info.get("data_fingerprint") != fingerprint:
            raise DataError(
                f"the data differs from the data {folder.root} was trained on: resume with "
                "the same dataset"
            )
        model.load_state_dict(ckpt.model.state_dict())
        start_epoch = int(info["epoch"]) + 1
        # Continue in the checkpoint's stage: the loop switches stages exactly as it would have.
        stage = str(info.get("stage", _stage_of(config, int(info["epoch"]), info["seconds"])))
        optimizer, scheduler = _make_optimizer(model, stage, config.learning_rate, config)
        if ckpt.optimizer_state is not None:
            optimizer.load_state_dict(ckpt.optimizer_state)
            scheduler.load_state_dict(info["scheduler"])
        rng.bit_generator.state = info["rng_state"]
        best_val, best_epoch = float(info["best_val"]), int(info["best_epoch"])
        bad_epochs, seconds = int(info["bad_epochs"]), float(info["seconds"])
        if folder.best.is_file():
            best_state = load_checkpoint(folder.best, device=dev).model.state_dict()
        folder.truncate_metrics(start_epoch)
        say(f"resuming {folder.root} at epoch {start_epoch}")
    elif folder is not None:
        if folder.last.exists():
            raise FlinnError(
                f"{folder.root} already holds a training run: use --resume or another --out"
            )
        folder.root.mkdir(parents=True, exist_ok=True)
        save_config(config, folder.config)
        folder.metrics.write_text("")

    history = folder.read_metrics() if folder is not None else []
    if resume:
        initial_val = float(folder.read_summary().get("initial_validation_error", math.nan))
    else:
        initial_val = _validation_error(model, x_val, u_val)
        if folder is not None:
            folder.write_summary({"stopped": "running", "initial_validation_error": initial_val})
    stopped = "epochs"
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=config.epochs,
            initial=start_epoch,
            desc="training",
            unit="epoch",
            file=sys.stderr,
            dynamic_ncols=True,
        )
    epoch = start_epoch
    try:
        for epoch in range(start_epoch, config.epochs):
            new_stage = "stage2" if stage == "stage2" else _stage_of(config, epoch, seconds)
            if new_stage != stage:
                # Stage 2 starts from the best stage-1 model with a fresh optimizer.
                model.load_state_dict(best_state)
                stage = new_stage
                optimizer, scheduler = _make_optimizer(model, stage, config.learning_rate, config)
                best_val, bad_epochs = math.inf, 0
            epoch_start = time.perf_counter()
            window = min(config.window_for_epoch(epoch), sampler.max_window())
            terms = _train_epoch(
                model,
                optimizer,
                config,
                stage,
                sampler,
                zero_sampler,
                window,
                rng,
                eps3,
                weights,
                say,
            )
            val = _validation_error(model, x_val, u_val)
            if not math.isfinite(val):
                raise TrainingDiverged(
                    f"validation error is not finite at epoch {epoch}; the last good "
                    "checkpoints are kept"
                )
            scheduler.step(val)
            improved = val < best_val
            if improved:
                best_val, best_epoch, bad_epochs = val, epoch, 0
                best_state = copy.deepcopy(model.state_dict())
            else:
                bad_epochs += 1
            seconds += time.perf_counter() - epoch_start
            row = {
                "epoch": epoch,
                "stage": stage,
                "window": window,
                "lr": optimizer.param_groups[0]["lr"],
                **{k: terms[k] for k in ("total", "l1", "l2", "l3", "l4")},
                "controllability": terms["controllability"],
                "max_abs_v": terms["max_abs_v"],
                "val_error": val,
                "best_val_error": best_val,
                "seconds": seconds,
            }
            history.append(row)
            if folder is not None:
                info = {
                    **info_base,
                    "epoch": epoch,
                    "stage": stage,
                    "best_val": best_val,
                    "best_epoch": best_epoch,
                    "bad_epochs": bad_epochs,
                    "seconds": seconds,
                    "rng_state": rng.bit_generator.state,
                    "scheduler": scheduler.state_dict(),
                }
                if improved:
                    save_checkpoint(folder.best, model, {**info, "kind": "best"})
                save_checkpoint(folder.last, model, {**info, "kind": "last"}, optimizer)
                folder.append_metrics(row)
            if bar is not None:
                bar.set_postfix(
                    loss=f"{terms['total']:.3g}", val=f"{val:.3g}", best=f"{best_val:.3g}", m=window
                )
                bar.update(1)
            if bad_epochs >= config.early_stop_patience and stage != "stage1":
                stopped = "early-stop"
                break
            # The budget counts training time over all sessions, so a resumed run stops
            # where the uninterrupted one would have.
            if config.max_minutes is not None and seconds / 60.0 >= config.max_minutes:
                stopped = "time-budget"
                break
    except KeyboardInterrupt:
        stopped = "interrupted"
        say(
            "interrupted: the last finished epoch is saved"
            + (f"; continue with: flinn train --resume {folder.root}" if folder else "")
        )
    finally:
        if bar is not None:
            bar.close()
    model.load_state_dict(best_state)
    model.eval()
    if folder is not None:
        folder.write_summary(
            {
                "stopped": stopped,
                "epochs_run": len(history),
                "best_epoch": best_epoch,
                "best_validation_error": best_val,
                "initial_validation_error": initial_val,
                "seconds": seconds,
                "eps3": eps3,
                "trajectories": {"train": len(train_set), "validation": len(val_set)},
                "system": dataset.system,
                "state_names": list(dataset.state_names),
                "dt": dataset.dt,
                "device": str(dev),
                "threads": torch.get_num_threads(),
                "eigenvalues_A": [
                    [float(e.real), float(e.imag)] for e in np.linalg.eigvals(model.state_space().A)
                ],
            }
        )
    return FitResult(
        model=model,
        run_dir=folder.root if folder else None,
        history=history,
        best_epoch=best_epoch,
        best_validation_error=best_val,
        initial_validation_error=initial_val,
        stopped=stopped,
        seconds=seconds,
    )


def _train_epoch(
    model: FLNet,
    optimizer: torch.optim.Optimizer,
    config: TrainConfig,
    stage: str,
    sampler: WindowSampler,
    zero_sampler: WindowSampler | None,
    window: int,
    rng: np.random.Generator,
    eps3: float,
    weights: Tensor,
    say: Callable[[str], None],
) -> dict[str, float]:
    """``steps_per_epoch`` Adam steps; returns the mean of each loss term over the epoch."""
    model.train()
    source = zero_sampler if stage == "stage1" else sampler
    window = min(window, source.max_window())
    loss_weights: LossWeights = config.loss
    if stage == "stage1":
        # With u = 0, v = gamma(x) and beta plays no part; L4 waits for stage 2.
        loss_weights = LossWeights(loss_weights.a1, loss_weights.a2, loss_weights.a3, 0.0)
    sums: dict[str, float] = {}
    good = copy.deepcopy(model.state_dict()), copy.deepcopy(optimizer.state_dict())
    bad_streak, done = 0, 0
    params = [p for group in optimizer.param_groups for p in group["params"]]
    for _ in range(config.steps_per_epoch):
        x, u = source.sample(config.batch_size, window, rng)
        terms = flinn_loss(
            model, x, u, eps3=eps3, weights=loss_weights, state_weights=weights, eps2=config.eps2
        )
        optimizer.zero_grad(set_to_none=True)
        ok = bool(torch.isfinite(terms.total))
        if ok:
            terms.total.backward()
            norm = torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
            ok = bool(torch.isfinite(norm))
        if ok:
            optimizer.step()
            ok = all(bool(torch.isfinite(p).all()) for p in params)
        if not ok:
            bad_streak += 1
            model.load_state_dict(good[0])
            optimizer.load_state_dict(good[1])
            for group in optimizer.param_groups:
                group["lr"] *= 0.5
            say(
                f"non-finite loss or weights at window m={window}: restored the last good "
                f"state and halved the learning rate to {optimizer.param_groups[0]['lr']:.2g}"
            )
            if bad_streak >= MAX_BAD_STEPS:
                raise TrainingDiverged(
                    f"training diverged: {bad_streak} non-finite steps in a row; the last good "
                    "checkpoints are kept (try a smaller learning_rate or window)"
                )
            continue
        bad_streak = 0
        done += 1
        for k, v in terms.as_floats().items():
            sums[k] = sums.get(k, 0.0) + v
    if not done:
        raise TrainingDiverged(
            f"training diverged: no finite step in a whole epoch at window m={window}; the "
            "last good checkpoints are kept (try a smaller learning_rate or window)"
        )
    return {k: v / done for k, v in sums.items()}
