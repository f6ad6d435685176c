"""What makes a checkpoint's tensors trustworthy: a checksum of each, finite weights, sane
bounds and structure.

A checkpoint written by flinn carries the SHA-256 of every tensor in its metadata, so one
changed number (a flipped bit, an edit) is refused at load rather than exported. Checkpoints
written before checksums existed still load; the value checks below apply to every one.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from torch import Tensor

from ..errors import CheckpointError

__all__ = ["CHECKSUMS_KEY", "check_checksums", "check_tensor_values", "tensor_checksums"]

#: The safetensors metadata key holding ``{tensor name: sha256 hex digest}`` as JSON.
CHECKSUMS_KEY = "sha256"

# The training domain: +-inf where unknown (never NaN, never an inverted box).
_BOUNDS = ("x_min", "x_max", "u_min", "u_max")


def _digest(tensor: Tensor) -> str:
    """SHA-256 of a tensor's bytes as safetensors stores them (C order, little-endian)."""
    raw = tensor.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy()
    return hashlib.sha256(raw.data).hexdigest()


def tensor_checksums(tensors: dict[str, Tensor]) -> str:
    """The JSON text of ``{name: sha256}`` for every tensor, as saved in the metadata."""
    return json.dumps({name: _digest(t) for name, t in sorted(tensors.items())})


def check_checksums(path: Path, tensors: dict[str, Tensor], text: str | None) -> None:
    """CheckpointError unless every tensor matches its recorded checksum (``text``, the
    metadata's JSON; None for a checkpoint saved before checksums: nothing to check)."""
    if text is None:
        return
    try:
        recorded = json.loads(text)
    except (ValueError, RecursionError):
        recorded = None
    if not isinstance(recorded, dict) or set(recorded) != set(tensors):
        raise CheckpointError(f"{path} has damaged checksums: they do not list its tensors")
    changed = sorted(name for name, t in tensors.items() if recorded[name] != _digest(t))
    if changed:
        shown = ", ".join(changed[:3]) + (", ..." if len(changed) > 3 else "")
        raise CheckpointError(
            f"{path} was changed after flinn wrote it: the tensor(s) {shown} do not match "
            "their checksums (restore the file, or retrain)"
        )


def check_tensor_values(path: Path, weights: dict[str, Tensor]) -> None:
    """CheckpointError (one line) for a model whose numbers cannot be right: a non-finite
    weight, a NaN or inverted training domain, a sign other than +-1, a permutation that is
    not one, or a normaliser's std that is not positive."""

    def bad(name: str, problem: str) -> CheckpointError:
        return CheckpointError(f"{path} has an impossible model: {name} {problem}")

    for name, value in weights.items():
        if not value.is_floating_point():
            continue
        leaf = name.rsplit(".", 1)[-1]
        if leaf in _BOUNDS:
            if torch.isnan(value).any():
                raise bad(name, "is NaN")
            continue
        if not torch.isfinite(value).all():
            raise bad(name, "holds NaN or infinite values")
        if leaf == "sign" and not (value.abs() == 1).all():
            raise bad(name, "must hold only +1 and -1")
        if leaf == "std" and not (value > 0).all():
            raise bad(name, "must be positive")
        if leaf == "permutation" and not _is_permutation(value):
            raise bad(name, "is not a permutation matrix")
    for prefix in {n.rsplit(".", 1)[0] if "." in n else "" for n in weights}:
        _check_box(weights, prefix, "x", bad)
        _check_box(weights, prefix, "u", bad)


def _is_permutation(p: Tensor) -> bool:
    if p.ndim != 2 or p.shape[0] != p.shape[1]:
        return False
    ones = p == 1
    return bool(((p == 0) | ones).all() and (ones.sum(0) == 1).all() and (ones.sum(1) == 1).all())


def _check_box(weights: dict[str, Tensor], prefix: str, var: str, bad) -> None:  # noqa: ANN001
    dot = f"{prefix}." if prefix else ""
    lo, hi = weights.get(f"{dot}{var}_min"), weights.get(f"{dot}{var}_max")
    if lo is None or hi is None or lo.shape != hi.shape:
        return
    # Either a finite range, or -inf..+inf where the domain is unknown (an old checkpoint).
    unknown = (lo == -torch.inf) & (hi == torch.inf)
    known = torch.isfinite(lo) & torch.isfinite(hi) & (lo <= hi)
    if not (unknown | known).all():
        raise bad(
            f"{dot}{var}_min/{var}_max",
            "is not a box: each range must be finite with min <= max (or -inf to inf)",
        )
