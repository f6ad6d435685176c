"""The layout of a training run folder, so every part of flinn names files the same way."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..atomic import atomic_write_text

__all__ = ["RunFolder", "new_run_path"]


def new_run_path(root: str | Path = "runs", prefix: str = "train") -> Path:
    """A fresh, dated folder name under ``root`` (not created)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(root) / f"{prefix}-{stamp}"
    k = 1
    while path.exists():
        k += 1
        path = Path(root) / f"{prefix}-{stamp}-{k}"
    return path


@dataclass(frozen=True)
class RunFolder:
    """Paths inside a run folder.

    ``config.toml``: the resolved configuration; ``metrics.jsonl``: one JSON line per epoch;
    ``best.safetensors`` / ``last.safetensors``: checkpoints; ``summary.json``: the outcome;
    ``data.npz``: the training data when flinn simulated it.
    """

    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.toml"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.jsonl"

    @property
    def best(self) -> Path:
        return self.root / "best.safetensors"

    @property
    def last(self) -> Path:
        return self.root / "last.safetensors"

    @property
    def summary(self) -> Path:
        return self.root / "summary.json"

    @property
    def data(self) -> Path:
        return self.root / "data.npz"

    def write_summary(self, summary: dict[str, Any]) -> None:
        atomic_write_text(self.summary, json.dumps(summary, indent=2) + "\n")

    def read_summary(self) -> dict[str, Any]:
        return json.loads(self.summary.read_text()) if self.summary.is_file() else {}

    def read_metrics(self) -> list[dict[str, Any]]:
        if not self.metrics.is_file():
            return []
        return [json.loads(line) for line in self.metrics.read_text().splitlines() if line]

    def truncate_metrics(self, epochs: int) -> None:
        """Keep the first ``epochs`` lines (the epochs the last checkpoint has seen)."""
        rows = self.read_metrics()[:epochs]
        atomic_write_text(self.metrics, "".join(json.dumps(r) + "\n" for r in rows))

    def append_metrics(self, row: dict[str, Any]) -> None:
        with open(self.metrics, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(row) + "\n")
