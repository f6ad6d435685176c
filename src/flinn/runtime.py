"""Process-wide runtime choices: torch thread count and device selection."""

from __future__ import annotations

import os

import torch

__all__ = ["resolve_device", "set_threads"]


def set_threads(threads: int | None = None) -> int:
    """Set torch's intra-op thread count; ``None`` reads ``FLINN_THREADS`` (default 1).

    One thread is the default because small batched ops on a busy 2-core machine ran about
    50x slower with 2 threads than with 1. Returns the count in force.
    """
    if threads is None:
        threads = int(os.environ.get("FLINN_THREADS", "1"))
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)
    return torch.get_num_threads()


def resolve_device(device: str = "auto") -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; otherwise ``torch.device(device)``."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' was requested but CUDA is not available here")
    return dev
