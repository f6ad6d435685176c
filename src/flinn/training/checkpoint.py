"""Checkpoints: weights in safetensors plus plain JSON metadata; loading runs no code.

A checkpoint may come from anywhere, so reading one is defensive: the sizes in its JSON
header are checked against fixed limits and against the tensors the file really holds
(whose shapes safetensors gives without reading data) *before* a model is built, so a
hostile header cannot make flinn allocate or loop far beyond the file's own size.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file
from torch import Tensor

from ..atomic import atomic_write
from ..errors import CheckpointError, FlinnError
from .checkpoint_integrity import (
    CHECKSUMS_KEY,
    check_checksums,
    check_tensor_values,
    tensor_checksums,
)

__all__ = ["CHECKPOINT_FORMAT", "LIMITS", "Checkpoint", "load_checkpoint", "save_checkpoint"]

CHECKPOINT_FORMAT = "flinn.checkpoint"
CHECKPOINT_VERSION = 1
_MODEL, _OPTIM = "model.", "optim."

#: What a checkpoint's architecture may ask for; far above any model flinn trains (the
#: paper's are n <= 4, one block, two hidden layers of 64), far below a machine's limits.
#: ``networks`` bounds ``blocks * n``, the number of coupling networks. The number of inputs
#: is bounded by ``n`` (and its controllability indices must sum to ``n``).
LIMITS = {"n": 64, "width": 4096, "hidden_layers": 8, "blocks": 64, "networks": 1024}
_MAX_FILE_HEADER = 8 * 2**20  # bytes of safetensors' own JSON header (tensor table + metadata)
_MAX_JSON_HEADER = 2**20  # characters of flinn's JSON header (architecture, info, optimizer)
_MAX_JSON_DEPTH = 32
_FLOAT_MAX = torch.finfo(torch.float64).max  # a JSON int beyond it has no float
_DTYPES = {
    "BOOL": torch.bool,
    "U8": torch.uint8,
    "I8": torch.int8,
    "I16": torch.int16,
    "I32": torch.int32,
    "I64": torch.int64,
    "F16": torch.float16,
    "BF16": torch.bfloat16,
    "F32": torch.float32,
    "F64": torch.float64,
}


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
        # Without inputs/indices for one input: such a checkpoint is byte for byte the old one.
        "model_config": model.config.to_dict(),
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
        CHECKSUMS_KEY: tensor_checksums(tensors),
    }
    return atomic_write(path, lambda p: save_file(tensors, str(p), metadata=metadata))


def _one_line(exc: BaseException | str, limit: int = 300) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _unreadable(path: Path, reason: Any) -> CheckpointError:
    return CheckpointError(
        f"{path} is not a readable flinn checkpoint (corrupt, truncated or another format): "
        f"{_one_line(reason)}"
    )


@dataclass(frozen=True)
class _Entry:
    shape: tuple[int, ...]
    dtype: str


def _check_file_header(path: Path) -> None:
    """safetensors' first 8 bytes give its header's length: refuse a huge one unread."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        prefix = fh.read(8)
    if len(prefix) < 8:
        raise _unreadable(path, f"only {size} bytes")
    length = int.from_bytes(prefix, "little")
    if length > min(_MAX_FILE_HEADER, size - 8):
        raise _unreadable(path, f"a header of {length} bytes in a file of {size}")


def _json_depth(value: Any) -> int:
    """Nesting depth of parsed JSON, without recursion."""
    depth, stack = 0, [(value, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, (dict, list)):
            depth = max(depth, level)
            if depth > _MAX_JSON_DEPTH:
                break
            children = item.values() if isinstance(item, dict) else item
            stack.extend((child, level + 1) for child in children)
    return depth


def _parse_header(path: Path, text: Any) -> dict[str, Any]:
    if not isinstance(text, str):
        raise CheckpointError(f"{path} has no flinn header")
    if len(text) > _MAX_JSON_HEADER:
        raise CheckpointError(
            f"{path} has a header of {len(text)} characters (at most {_MAX_JSON_HEADER})"
        )
    try:
        header = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, too-long ints, nesting
        raise CheckpointError(f"{path} has a damaged header: {_one_line(exc)}") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path} has a damaged header: not a JSON object")
    if _json_depth(header) > _MAX_JSON_DEPTH:
        raise CheckpointError(f"{path} has a header nested deeper than {_MAX_JSON_DEPTH}")
    return header


def _read_index(path: Path) -> tuple[dict[str, _Entry], dict[str, Any], str | None]:
    """The tensors' names, shapes and dtypes, flinn's header and the tensors' checksums
    (None in a checkpoint saved before them); no tensor data is read."""
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        _check_file_header(path)
        with safe_open(str(path), framework="pt") as fh:
            metadata = fh.metadata() or {}
            entries = {}
            for key in fh.keys():
                piece = fh.get_slice(key)
                entries[key] = _Entry(tuple(piece.get_shape()), str(piece.get_dtype()))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise _unreadable(path, exc) from None
    if metadata.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is a safetensors file but not a flinn checkpoint")
    if metadata.get("version") != str(CHECKPOINT_VERSION):
        raise CheckpointError(
            f"{path} has checkpoint version {_one_line(repr(metadata.get('version')), 40)}; "
            f"this flinn reads version {CHECKPOINT_VERSION}"
        )
    checksums = metadata.get(CHECKSUMS_KEY)
    return entries, _parse_header(path, metadata.get("header")), checksums


def _mlp_size(inputs: int, hidden: tuple[int, ...], outputs: int) -> tuple[int, int]:
    """``(parameters, tensors)`` of :class:`flinn.models.MLP`: a weight and a bias a layer."""
    widths = [inputs, *hidden, outputs]
    params = sum((a + 1) * b for a, b in zip(widths[:-1], widths[1:], strict=True))
    return params, 2 * (len(widths) - 1)


def _least_size(n: int, config: Any) -> tuple[int, int]:
    """A lower bound on ``(parameters, tensors)`` of ``FLNet(n, dt, config)``: its networks
    (which dominate), without the O(n^2) linear parts and normalisers."""
    m = config.inputs
    alpha = _mlp_size(n, config.alpha_hidden, m)
    beta = _mlp_size(n, config.beta_hidden, m * m)
    per_block = (2, 1) if n == 1 else _mlp_size(n - 1, config.coupling_hidden, 2)
    nets = n if n > 1 else 1
    return (
        alpha[0] + beta[0] + config.blocks * nets * per_block[0],
        alpha[1] + beta[1] + config.blocks * nets * per_block[1],
    )


def _architecture(
    path: Path, header: dict[str, Any], entries: dict[str, _Entry]
) -> tuple[int, float, Any]:
    """``(n, dt, ModelConfig)`` from the header, within :data:`LIMITS` and the file's size."""
    from ..models import ModelConfig

    def bad(problem: str) -> CheckpointError:
        return CheckpointError(f"{path} has an impossible model description: {problem}")

    if "n" not in header or "dt" not in header or "model_config" not in header:
        raise CheckpointError(
            f"{path} has an incomplete model description: it needs n, dt and model_config"
        )
    n, dt = header["n"], header["dt"]
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= LIMITS["n"]:
        raise bad(f"n must be an int in [1, {LIMITS['n']}], got {_one_line(repr(n), 40)}")
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not 0 < dt <= _FLOAT_MAX:
        raise bad(f"dt must be a positive number, got {_one_line(repr(dt), 40)}")
    try:
        config = ModelConfig.from_dict(header["model_config"])
    except (FlinnError, TypeError) as exc:
        raise bad(_one_line(exc)) from None
    for name in ("alpha_hidden", "beta_hidden", "coupling_hidden"):
        widths = getattr(config, name)
        if len(widths) > LIMITS["hidden_layers"] or max(widths, default=1) > LIMITS["width"]:
            raise bad(
                f"{name} must have at most {LIMITS['hidden_layers']} layers of at most "
                f"{LIMITS['width']}, got {_one_line(repr(widths), 60)}"
            )
    if config.blocks > LIMITS["blocks"] or config.blocks * n > LIMITS["networks"]:
        raise bad(f"{config.blocks} blocks for {n} states is beyond {LIMITS}")
    if config.inputs > n:
        raise bad(f"{config.inputs} inputs for {n} states (at most one input per state)")
    if config.indices is not None and sum(config.indices) != n:
        raise bad(
            f"controllability indices {_one_line(repr(config.indices), 60)} do not sum to n = {n}"
        )
    least_params, least_tensors = _least_size(n, config)
    model_entries = [e for k, e in entries.items() if k.startswith(_MODEL)]
    held = sum(math.prod(e.shape) for e in model_entries)
    if least_params > held or least_tensors > len(model_entries):
        raise bad(
            f"the architecture needs at least {least_params} numbers in {least_tensors} "
            f"tensors, the file holds {held} in {len(model_entries)}"
        )
    return n, float(dt), config


def _check_shapes(path: Path, model: Any, entries: dict[str, _Entry]) -> None:
    """Every saved model tensor has the shape and dtype of the model's own."""
    for name, value in model.state_dict().items():
        entry = entries.get(_MODEL + name)
        if entry is None:
            continue  # missing ones are load_state_dict's call (its hooks may default them)
        if entry.shape != tuple(value.shape) or _DTYPES.get(entry.dtype) != value.dtype:
            raise CheckpointError(
                f"{path} does not match its model description: {name} is "
                f"{entry.dtype}{list(entry.shape)}, the model needs "
                f"{str(value.dtype).removeprefix('torch.')}{list(value.shape)}"
            )


def _optimizer_state(
    path: Path, header: dict[str, Any], tensors: dict[str, Tensor], num_params: int
) -> dict[str, Any] | None:
    if "optimizer_param_groups" not in header:
        return None
    groups = header["optimizer_param_groups"]
    ids: list[int] = []
    ok = isinstance(groups, list)
    for group in groups if ok else ():
        params = group.get("params") if isinstance(group, dict) else None
        if not isinstance(params, list) or not all(
            isinstance(i, int) and not isinstance(i, bool) for i in params
        ):
            ok = False
            break
        ids.extend(params)
    if not ok or len(set(ids)) != len(ids) or not all(0 <= i < num_params for i in ids):
        raise CheckpointError(f"{path} has a damaged optimizer state: bad parameter groups")
    state: dict[int, dict[str, Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith(_OPTIM):
            idx, _, name = key[len(_OPTIM) :].partition(".")
            if not (idx.isdecimal() and idx.isascii() and name and int(idx) in ids):
                raise CheckpointError(
                    f"{path} has a damaged optimizer state: tensor {_one_line(repr(key), 80)}"
                )
            state.setdefault(int(idx), {})[name] = value
    for group in groups:  # JSON has no tuples; Adam's betas is one
        if isinstance(group.get("betas"), list):
            group["betas"] = tuple(group["betas"])
    return {"state": dict(sorted(state.items())), "param_groups": groups}


def load_checkpoint(
    path: str | Path, device: torch.device | str = "cpu", expect_n: int | None = None
) -> Checkpoint:
    """Rebuild the model saved in ``path``; clear CheckpointError for any bad file."""
    from ..feedback import ControllableFLNet

    path = Path(path)
    entries, header, checksums = _read_index(path)
    n, dt, config = _architecture(path, header, entries)
    if expect_n is not None and n != expect_n:
        raise CheckpointError(f"{path} holds a model for {n} states, but {expect_n} were expected")
    info = header.get("info", {})
    if not isinstance(info, dict):
        raise CheckpointError(f"{path} has a damaged header: info is not a JSON object")
    maps = None
    if config.prior is not None:
        from .prior import prior_maps

        try:
            maps = prior_maps(config.prior, near=path.parent)
        except FlinnError as exc:
            raise CheckpointError(f"{path}: its prior cannot be rebuilt: {exc}") from None
    try:
        # As large as the file's tensors, at most (checked).
        model = ControllableFLNet(n, dt, config, prior=maps)
    except FlinnError as exc:
        raise CheckpointError(f"{path} has an impossible model description: {exc}") from None
    _check_shapes(path, model, entries)
    try:
        with safe_open(str(path), framework="pt") as fh:
            tensors = {key: fh.get_tensor(key) for key in fh.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise _unreadable(path, exc) from None
    weights = {k[len(_MODEL) :]: v for k, v in tensors.items() if k.startswith(_MODEL)}
    check_tensor_values(path, weights)
    try:
        model.load_state_dict(weights, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(
            f"{path} does not match its model description: {_one_line(exc)}"
        ) from None
    model.to(device)
    optimizer_state = _optimizer_state(path, header, tensors, len(list(model.parameters())))
    # Last: a file whose structure is wrong gets the more telling message above.
    check_checksums(path, tensors, checksums)
    return Checkpoint(model=model, info=info, optimizer_state=optimizer_state)
