"""Numpy exports written before the export graphs became one m-input path still load and give
the same answers: ``tests/fixtures/numpy_exports`` holds files written by main at c88fdcc
(version 1, one input; version 2, two inputs) and that code's outputs
(``generate.py`` there wrote them)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flinn.export import NumpyController

FIXTURES = Path(__file__).parents[1] / "fixtures" / "numpy_exports"


@pytest.mark.parametrize("version", [1, 2])
def test_a_numpy_export_written_by_the_old_code_gives_its_answers(version: int) -> None:
    path = FIXTURES / f"controller_v{version}.npz"
    with np.load(path, allow_pickle=False) as data:
        assert json.loads(str(data["__meta__"]))["version"] == version
    runner = NumpyController.load(path)
    assert runner.m == version  # the version-1 file is the one-input case
    with np.load(FIXTURES / f"steps_v{version}.npz", allow_pickle=False) as steps:
        record = {k: steps[k] for k in steps.files}
    x = record["x"]
    assert record["saturated0"].any() and not record["saturated0"].all()  # both regimes
    for k in range(3):
        got = runner.step(x + 0.01 * k, record[f"q{k}"])
        np.testing.assert_allclose(got[0], record[f"u{k}"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[1], record[f"q_next{k}"], rtol=0, atol=1e-12)
        for name, flag in zip(("x_outside", "u_outside", "saturated"), got[2:], strict=True):
            np.testing.assert_array_equal(flag, record[f"{name}{k}"])
            assert flag.shape == record[f"{name}{k}"].shape
