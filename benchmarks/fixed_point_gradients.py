"""C2 at its exact linearization: each loss term's gradient against the validation metric's.

    python benchmarks/fixed_point_gradients.py

The start is benchmarks/fixed_point_run.py's (the true C2 as a prior, zero corrections,
the C2 recipe). On the training split: the gradient of each weighted term (a1 L1 .. a5 L5)
over 32 batches of the recipe's size at window 10 (the first curriculum stage) and 50 (the
recipe's window), per parameter group; of the validation metric (mean |x_hat - x| / std_x
over every validation trajectory's 400 steps); the cosine of each with the validation's; the
one-step z residual of the exact start (is ``z[k+1] = A z[k] + B v[k]`` exact under the
zero-order hold?); and the validation error after one epoch (50 Adam steps) at several
learning rates. Writes ``docs/results/fixed_point/gradients.json``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from fixed_point_run import exact_start_config
from torch import Tensor

from flinn.generation import simulate_dataset
from flinn.losses import LossTerms, LossWeights, flinn_loss
from flinn.models import FLNet
from flinn.systems import get_system
from flinn.training.problem import Problem, prepare, validation_error

OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "fixed_point" / "gradients.json"
GROUPS = {"phi": "inn.", "alpha": "alpha_net.", "beta": "beta_net.", "A/B": "linear."}
TERMS = ("l1", "l2", "l3", "l4", "l5")
BATCHES = 32
#: The exact start's L1 (mean over the batches) per window, filled by :func:`_term_grads`.
L1_AT_START: dict[int, float] = {}


def _grad(model: FLNet, value: Tensor) -> Tensor:
    """d value / d every parameter, flattened (zeros where no gradient reaches)."""
    params = list(model.parameters())
    grads = torch.autograd.grad(value, params, allow_unused=True, retain_graph=True)
    return torch.cat(
        [
            (g if g is not None else torch.zeros_like(p)).flatten()
            for g, p in zip(grads, params, strict=True)
        ]
    ).double()


def _masks(model: FLNet) -> dict[str, Tensor]:
    parts = {name: [] for name in GROUPS}
    for pname, p in model.named_parameters():
        for group, prefix in GROUPS.items():
            parts[group].append(torch.full((p.numel(),), pname.startswith(prefix)))
    return {group: torch.cat(m) for group, m in parts.items()}


def _validation_grad(model: FLNet, problem: Problem, chunk: int = 100) -> Tensor:
    """Gradient of the validation metric (mean |x_hat - x| / std_x) on the whole split."""
    x, u = problem.x_val, problem.u_val
    count = x.shape[0] * (x.shape[1] - 1) * x.shape[2]
    total = None
    for s in range(0, x.shape[0], chunk):
        xb, ub = x[s : s + chunk], u[s : s + chunk]
        err = ((model.predict(xb, ub) - xb[:, 1:]).abs() / model.x_norm.std).sum() / count
        g = _grad(model, err)
        total = g if total is None else total + g
    return total


def _loss(model: FLNet, problem: Problem, x: Tensor, u: Tensor, weights: LossWeights) -> LossTerms:
    """The trainer's loss of one batch with ``weights`` (its eps, state weights and scales)."""
    return flinn_loss(
        model,
        x,
        u,
        eps3=problem.eps3,
        weights=weights,
        state_weights=problem.weights,
        eps2=problem.config.eps2,
        step_scale=problem.step_scale,
        step_weights=problem.step_weights,
    )


def _term_grads(model: FLNet, problem: Problem, window: int) -> dict[str, list[Tensor]]:
    """Per batch, the gradient of each weighted term a_i L_i (the recipe's weights)."""
    config, w = problem.config, problem.config.loss
    weights = {"l1": w.a1, "l2": w.a2, "l3": w.a3, "l4": w.a4, "l5": w.a5}
    rng = np.random.default_rng(1)
    out: dict[str, list[Tensor]] = {t: [] for t in TERMS}
    out["total"] = []
    values = []
    # a5 = 1 only to get L5's graph; its weight below is the recipe's.
    probe = dataclasses.replace(w, a5=1.0)
    for _ in range(BATCHES):
        x, u = problem.sampler.sample(config.batch_size, window, rng)
        terms = _loss(model, problem, x, u, probe)
        values.append(float(terms.l1))
        grads = {t: weights[t] * _grad(model, getattr(terms, t)) for t in TERMS}
        for t in TERMS:
            out[t].append(grads[t])
        out["total"].append(sum(grads.values()))
    L1_AT_START[window] = float(np.mean(values))
    return out


def _cos(a: Tensor, b: Tensor) -> float:
    na, nb = float(a.norm()), float(b.norm())
    return float(a @ b) / (na * nb) if na > 0 and nb > 0 else 0.0


def _gradient_rows(model: FLNet, problem: Problem, g_val: Tensor) -> list[list[object]]:
    masks = _masks(model)
    rows = [
        ["validation metric", "-", float(g_val.norm()), 1.0, "-", "-"]
        + [float(g_val[m].norm()) for m in masks.values()]
    ]
    for window in (10, 50):
        per_batch = _term_grads(model, problem, window)
        for term, gs in per_batch.items():
            mean = torch.stack(gs).mean(0)
            batch_norm = float(torch.stack([g.norm() for g in gs]).mean())
            batch_cos = float(np.mean([_cos(g, g_val) for g in gs]))
            rows.append(
                [term, window, float(mean.norm()), _cos(mean, g_val), batch_norm, batch_cos]
                + [float(mean[m].norm()) for m in masks.values()]
            )
    return rows


@torch.no_grad()
def _zoh_residual(model: FLNet, problem: Problem) -> list[list[object]]:
    """rms of ``phi(x[k+1]) - A phi(x[k]) - B v[k]`` over training windows, per z component,
    and relative to the rms of ``z[k+1] - z[k]``."""
    x, u = problem.sampler.sample(2048, 1, np.random.default_rng(2))
    z0, z1 = model.phi(x[:, 0]), model.phi(x[:, 1])
    v = model.input_to_v(x[:, 0], u[:, 0])
    pred = model.linear.step(z0, v)
    res = (z1 - pred).square().mean(0).sqrt()
    inc = (z1 - z0).square().mean(0).sqrt()
    return [
        [f"z{i + 1}", float(res[i]), float(inc[i]), float(res[i] / inc[i])] for i in range(len(res))
    ]


def _one_epoch(
    model: FLNet, problem: Problem, lr: float, window: int, group: str | None = None
) -> float:
    """Validation error after 50 Adam steps (the recipe's epoch, clip 10) at ``lr``, on every
    parameter or only on one of :data:`GROUPS` (the others held)."""
    model = copy.deepcopy(model)
    config = problem.config
    params = [
        p for name, p in model.named_parameters() if group is None or name.startswith(GROUPS[group])
    ]
    opt = torch.optim.Adam(params, lr=lr)
    rng = np.random.default_rng(3)
    for _ in range(config.steps_per_epoch):
        x, u = problem.sampler.sample(config.batch_size, window, rng)
        terms = _loss(model, problem, x, u, config.loss)
        opt.zero_grad()
        terms.total.backward()
        torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        opt.step()
    return validation_error(model, problem.x_val, problem.u_val)


def main() -> None:
    torch.set_num_threads(1)
    problem, model = prepare(
        simulate_dataset(get_system("c2"), seed=0), exact_start_config({}), device="cpu"
    )
    val0 = validation_error(model, problem.x_val, problem.u_val)
    g_val = _validation_grad(model, problem)
    with torch.no_grad():
        x = problem.x_val.reshape(-1, problem.dataset.n)
        b = model._gains(x)[1]
    report = {
        "initial_validation_error": val0,
        "eps3": problem.eps3,
        "groups": list(GROUPS),
        "gradient_header": [
            "term",
            "window",
            "norm of the mean gradient",
            "cosine with validation",
            "mean per-batch norm",
            "mean per-batch cosine",
        ]
        + [f"norm on {g}" for g in GROUPS],
        "gradients": _gradient_rows(model, problem, g_val),
        "l1_at_start": {str(k): v for k, v in L1_AT_START.items()},
        "zoh_header": ["component", "rms residual", "rms increment", "ratio"],
        "zoh_residual": _zoh_residual(model, problem),
        "beta_floor": {
            "eps1": model.config.eps1,
            "min |p(b)| on validation states": float(b.abs().min()),
        },
        "one_epoch_header": [
            "learning rate",
            "window",
            "trained",
            "validation error after one epoch",
        ],
        "one_epoch": [],
    }
    lr0 = problem.config.learning_rate
    for lr in (lr0, lr0 / 10, lr0 / 100):
        for window in (10, 50):
            report["one_epoch"].append([lr, window, "all", _one_epoch(model, problem, lr, window)])
            print(report["one_epoch"][-1], flush=True)
    for group in GROUPS:
        report["one_epoch"].append([lr0, 10, group, _one_epoch(model, problem, lr0, 10, group)])
        print(report["one_epoch"][-1], flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(report, indent=1) + "\n")
    for row in report["gradients"]:
        print(row)
    print(report["zoh_residual"], report["beta_floor"], val0)


if __name__ == "__main__":
    main()
