"""flinn collect's note on a dither too large for the model's training input range."""

from __future__ import annotations

import torch

from flinn.cli.collect import _dither_note


class _Model:
    """A model that stores a training domain: two states, two inputs in ``+-half``."""

    n, m = 2, 2

    def __init__(self, half: float) -> None:
        self.half = half

    def training_domain(self) -> tuple[torch.Tensor, ...]:
        x = torch.ones(2)
        u = torch.tensor([self.half, 2 * self.half])
        return -x, x, -u, u


def test_a_dither_over_half_the_input_range_gets_a_note_with_the_rms_to_use() -> None:
    note = _dither_note(_Model(0.12), 1.0)
    assert note is not None
    assert "8.3x the model's training input half-range 0.12" in note
    assert "about 0.024" in note  # a fifth of the narrower input's half-range


def test_a_dither_within_the_range_or_a_model_without_one_gets_none() -> None:
    assert _dither_note(_Model(5.0), 1.0) is None  # the built-in systems' scale
    assert _dither_note(_Model(0.12), 0.02) is None

    class Bare:  # a model built by hand stores no domain
        n, m = 2, 1

    assert _dither_note(Bare(), 1.0) is None
