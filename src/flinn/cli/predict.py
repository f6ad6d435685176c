"""``flinn predict``: open-loop predictions of a trained model."""

from __future__ import annotations

import argparse

import numpy as np

from .model_logs import logs_for_model
from .options import add_model, finish_parser
from .output import check_out

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``predict`` to the subcommands."""
    p = sub.add_parser("predict", help="open-loop predictions of a trained model")
    add_model(p)
    p.add_argument("--data", required=True, help="data to predict, .npz or .csv")
    p.add_argument("--out", required=True, help="predicted trajectories, .npz or .csv")
    finish_parser(p, run, force=True)


def run(args: argparse.Namespace) -> int:
    """Write the model's open-loop predictions of ``--data`` to ``--out``, and say how much
    of the data lies outside the model's training domain."""
    from ..data import Dataset
    from ..evaluation.prediction import predict_dataset
    from ..feedback import TrustRegion
    from ..training import load_run

    check_out(args, args.out, "--out", {"--data": args.data, "the model": args.model})
    ckpt = load_run(args.model)
    dataset = logs_for_model(Dataset.load(args.data), ckpt.info)
    preds = predict_dataset(ckpt.model, dataset)
    u = [t.u for t in dataset]
    domain = _domain_report(TrustRegion.of_model(ckpt.model), dataset)
    out = Dataset(
        np.stack(preds) if dataset.is_dense else preds,
        np.stack(u) if dataset.is_dense else u,
        dataset.dt,
        dataset.system,
        dataset.state_names,
        metadata={
            "prediction": {"model": str(args.model), "data": str(args.data)},
            "out_of_domain": domain,
        },
    )
    out.save(args.out)  # .npz, or .csv and .csv.gz by the suffix
    print(f"wrote {args.out}: open-loop predictions of {len(preds)} trajectories")
    outside = ", ".join(
        f"{name} {f:.1%}" for name, f in zip(dataset.state_names, domain["x_fraction"], strict=True)
    )
    print(
        f"outside the model's training domain: {domain['samples_fraction']:.1%} of samples "
        f"(states: {outside}; input {domain['u_fraction']:.1%})"
    )
    return 0


def _domain_report(region, dataset) -> dict:  # noqa: ANN001
    """Fractions of the logged samples outside the training domain (the trust region)."""
    x = np.concatenate([t.x for t in dataset])
    u = np.concatenate([t.u for t in dataset])
    flags = region.flags(x, u)
    return {
        "known": region.known,
        "samples_fraction": float(flags.out_of_domain.mean()),
        "x_fraction": flags.x_outside.mean(axis=0).tolist(),
        "u_fraction": float(flags.u_outside.mean()),
        "domain": region.to_dict(),
    }
