"""Figures: files are written, and the caller's matplotlib backend is left alone."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

from flinn.evaluation.metrics import error_curve
from flinn.evaluation.plots import plot_dataset, plot_error_curves
from flinn.generation import simulate_dataset
from flinn.systems import C1


def test_plots_write_files_and_keep_the_backend(tmp_path: Path) -> None:
    before = matplotlib.get_backend()
    matplotlib.use("svg")  # a backend the plots would have replaced with Agg
    try:
        data = simulate_dataset(C1(), trajectories=2, duration=0.05, rate=1000.0, seed=1)
        files = plot_dataset(data, tmp_path / "data")
        x = np.stack([t.x for t in data])
        curve = error_curve(x + 0.1, x, data.dt)
        files += plot_error_curves({"learned": curve}, ["x1", "x2"], tmp_path / "err")
        assert matplotlib.get_backend() == "svg"
        for f in files:
            assert f.is_file() and f.stat().st_size > 1000, f
        assert files[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        matplotlib.use(before)
