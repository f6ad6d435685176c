"""Checkpoints: weights in safetensors plus plain JSON metadata; loading runs no code."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import Tensor

from ..atomic import atomic_write
from ..errors import CheckpointError

__all__ = ["CHECKPOINT_FORMAT", "Checkpoint", "load_checkpoint", "save_checkpoint"]

CHECKPOINT_FORMAT = "flinn.checkpoint"
CHECKPOINT_VERSION = 1
_MODEL, _OPTIM = "model.", "optim."


@dataclass(frozen=True)
class Checkpoint:
    """What a checkpoint file holds.

    Attributes:
        model: the rebuilt :class:`flinn.models.FLNet` (on the requested device).
        info: the JSON metadata saved with it (state names, system, epoch, training state...).
        optimizer_state: an ``torch.optim`` state dict, or None if none was saved.
    """

    model: Any
    info: dict[str, Any]
    optimizer_state: dict[str, Any] | None


def save_checkpoint(
    path: str | Path,
    model: Any,
    info: dict[str, Any] | None = None,
    optimizer: torch.optim.Optimizer | None = None,
) -> Path:
    """Write ``model`` (an FLNet), its metadata and optionally Adam's state, atomically."""
    tensors: dict[str, Tensor] = {
        _MODEL + k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()
    }
    header: dict[str, Any] = {
        "n": model.n,
        "dt": model.dt,
        "model_config": asdict(model.config),
        "info": info or {},
    }
    if optimizer is not None:
        state = optimizer.state_dict()
        for idx, entries in state["state"].items():
            for key, value in entries.items():
                if not isinstance(value, Tensor):
                    value = torch.tensor(value)
                tensors[f"{_OPTIM}{idx}.{key}"] = value.detach().cpu().contiguous()
        header["optimizer_param_groups"] = state["param_groups"]
    metadata = {
        "format": CHECKPOINT_FORMAT,
        "version": str(CHECKPOINT_VERSION),
        "header": json.dumps(header),
    }
    return atomic_write(path, lambda p: save_file(tensors, str(p), metadata=metadata))


def _read(path: Path) -> tuple[dict[str, Tensor], dict[str, Any]]:
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        tensors = load_file(str(path))
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as fh:
            metadata = fh.metadata() or {}
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(
            f"{path} is not a readable flinn checkpoint (corrupt, truncated or another "
            f"format): {exc}"
        ) from None
    if metadata.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is a safetensors file but not a flinn checkpoint")
    if metadata.get("version") != str(CHECKPOINT_VERSION):
        raise CheckpointError(
            f"{path} has checkpoint version {metadata.get('version')!r}; this flinn reads "
            f"version {CHECKPOINT_VERSION}"
        )
    try:
        header = json.loads(metadata["header"])
    except (KeyError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path} has a damaged header: {exc}") from None
    return tensors, header


def load_checkpoint(
    path: str | Path, device: torch.device | str = "cpu", expect_n: int | None = None
) -> Checkpoint:
    """Rebuild the model saved in ``path``; clear CheckpointError for any bad file."""
    from ..models import FLNet, ModelConfig

    path = Path(path)
    tensors, header = _read(path)
    try:
        n, dt = int(header["n"]), float(header["dt"])
        config = ModelConfig.from_dict(header["model_config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path} has an incomplete model description: {exc}") from None
    if expect_n is not None and n != expect_n:
        raise CheckpointError(f"{path} holds a model for {n} states, but {expect_n} were expected")
    model = FLNet(n, dt, config)
    weights = {k[len(_MODEL) :]: v for k, v in tensors.items() if k.startswith(_MODEL)}
    try:
        model.load_state_dict(weights, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise CheckpointError(f"{path} does not match its model description: {first}") from None
    model.to(device)
    optimizer_state = None
    if "optimizer_param_groups" in header:
        state: dict[int, dict[str, Tensor]] = {}
        for key, value in tensors.items():
            if key.startswith(_OPTIM):
                idx, name = key[len(_OPTIM) :].split(".", 1)
                state.setdefault(int(idx), {})[name] = value
        optimizer_state = {
            "state": dict(sorted(state.items())),
            "param_groups": header["optimizer_param_groups"],
        }
    return Checkpoint(model=model, info=header.get("info", {}), optimizer_state=optimizer_state)
