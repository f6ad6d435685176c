"""Process-wide runtime choices: torch thread count and device selection."""

from __future__ import annotations

import os
import re

import torch

from .errors import ConfigError

__all__ = ["available_cores", "max_threads", "resolve_device", "set_threads"]

_DEVICE_FORMS = "auto, cpu, cuda or cuda:N"


#: Torch threads allowed per CPU core: more only adds contention (and, by the thousand,
#: fails to start).
_THREADS_PER_CORE = 8
_MIN_THREADS_LIMIT = 64


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity where the platform has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def max_threads() -> int:
    """The largest thread count :func:`set_threads` accepts on this machine."""
    return max(_MIN_THREADS_LIMIT, _THREADS_PER_CORE * (os.cpu_count() or 1))


def set_threads(threads: int | None = None) -> int:
    """Set torch's intra-op thread count; ``None`` reads ``FLINN_THREADS`` (default 1).

    One thread is the default because small batched ops on a busy 2-core machine ran about
    50x slower with 2 threads than with 1. Returns the count in force.

    Raises:
        ConfigError: ``threads`` (or ``FLINN_THREADS``) is not an integer from 1 to
            :func:`max_threads`.
    """
    if threads is None:
        text = os.environ.get("FLINN_THREADS", "1")
        if not re.fullmatch(r"\s*\+?\d+\s*", text):
            raise ConfigError(f"FLINN_THREADS must be a positive integer, got {text!r}")
        threads, source = int(text), "FLINN_THREADS"
    else:
        source = "threads"
        # bool is an int subclass, and torch would truncate a float: refuse both.
        if isinstance(threads, bool) or not isinstance(threads, int):
            raise ConfigError(f"threads must be a positive integer, got {threads!r}")
    if threads < 1:
        raise ConfigError(f"{source} must be a positive integer (>= 1), got {threads}")
    most = max_threads()
    if threads > most:
        raise ConfigError(
            f"{source} must be at most {most} ({_THREADS_PER_CORE} per CPU core of this "
            f"machine), got {threads}"
        )
    torch.set_num_threads(threads)
    return torch.get_num_threads()


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.

    Anything else (``"meta"``, ``"mps"``, a typo) is refused: flinn trains and predicts on
    real memory only, and a meta tensor would fail much later with a torch traceback.

    Raises:
        ConfigError: an unknown device, or CUDA (or CUDA device N) not available here.
    """
    if isinstance(device, torch.device):
        device = str(device)
    if not isinstance(device, str):
        raise ConfigError(f"device must be one of {_DEVICE_FORMS}, got {device!r}")
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cpu":
        return torch.device("cpu")
    match = re.fullmatch(r"cuda(?::(\d+))?", device)
    if match is None:
        raise ConfigError(f"unknown device {device!r}; use {_DEVICE_FORMS}")
    if not torch.cuda.is_available():
        raise ConfigError(f"device {device!r} was requested but CUDA is not available here")
    if match.group(1) is None:
        return torch.device("cuda")
    index, count = int(match.group(1)), torch.cuda.device_count()
    if index >= count:
        raise ConfigError(
            f"device {device!r} was requested but this machine has {count} CUDA device(s) "
            f"(cuda:0 to cuda:{count - 1})"
        )
    return torch.device("cuda", index)
